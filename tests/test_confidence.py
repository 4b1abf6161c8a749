import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cleanmap_train import confidence as C
from cleanmap_train.paper_reference import TABLE1_EXAMPLES


@pytest.mark.parametrize("ex", TABLE1_EXAMPLES, ids=lambda e: e["name"])
def test_paper_table1(ex):
    out = C.confidence_scores(ex["scores"])
    assert float(out["gcs"]) == pytest.approx(ex.get("gcs_formula", ex["gcs"]), abs=1e-9)
    if "dpcs" in ex:
        assert float(out["dpcs"]) == pytest.approx(ex["dpcs"], abs=1e-9)


def test_table1_image2_values():
    out = C.confidence_scores({"visibility": 7, "blur_day": 2, "snow": 3, "occlusion": 2})
    assert float(out["penalty"]) == pytest.approx(1.4)
    assert float(out["gcs"]) == pytest.approx(5.6) and float(out["dpcs"]) == pytest.approx(7.0)


@pytest.mark.parametrize("s_l,expected", [(0, 0.0), (4, 2.0), (5, 5.0), (7, 7.0), (8, 6.0), (10, 8.0)])
def test_dpcs_branch_boundaries(s_l, expected):
    # P = 2.0 throughout: S_L=4 -> |4-2|, 5..7 -> S_L, 8 -> 8-2, 10 -> 10-2
    assert float(C.dpcs(s_l, 2.0)) == pytest.approx(expected)


def test_low_visibility_flaw_and_clamped_variant():
    assert float(C.gcs(1, 9.0)) == pytest.approx(8.0)  # the paper's |.| raises the score
    assert float(C.gcs(1, 9.0, variant="clamped")) == 0.0
    assert float(C.dpcs(1, 9.0, variant="clamped")) == 0.0
    assert float(C.dpcs(9, 9.5, variant="clamped")) == 0.0
    assert float(C.dpcs(9, 9.5)) == pytest.approx(-0.5)


def test_vectorised_numpy_and_torch_agree():
    s_l = np.array([0, 3, 5, 6, 7, 8, 10], dtype=float)
    p = np.array([1.0, 2.5, 3.0, 0.4, 9.0, 1.2, 0.0])
    want = np.array([0, 0.5, 5, 6, 7, 6.8, 10])
    np.testing.assert_allclose(C.dpcs(s_l, p), want)
    got = C.dpcs(torch.tensor(s_l), torch.tensor(p))
    assert isinstance(got, torch.Tensor)
    np.testing.assert_allclose(got.numpy(), want)


def test_logits_to_scores():
    logits = np.full((2, 11), -20.0)
    logits[0, 10] = 20.0  # certain "10"
    logits[1, 3] = 20.0   # certain "3"
    probs = C.score_distribution(logits)
    np.testing.assert_allclose(probs.sum(-1), 1.0)
    np.testing.assert_allclose(C.expected_score(probs), [10.0, 3.0], atol=1e-12)
    c_l = C.lane_clarity(np.array([0.0, 2.0]))
    np.testing.assert_allclose(c_l, [0.5, 1 / (1 + np.exp(-2))])
    np.testing.assert_allclose(C.lane_score(c_l), [5.0, 9.0])  # 0.5 -> 5, 0.881 -> 9
    s = C.vacw_score(probs, c_l)
    np.testing.assert_allclose(s, [5.0, 3.0 * (1 - c_l[1])])
    np.testing.assert_array_equal(C.ceil_score(s), [5, 1])
    tp = C.score_distribution(torch.tensor(logits))
    torch.testing.assert_close(C.expected_score(tp), torch.tensor([10.0, 3.0], dtype=torch.float64))


def test_lane_score_rounds_half_up():
    np.testing.assert_array_equal(C.lane_score(np.array([0.25, 0.35, 0.04, 0.05])), [3, 4, 0, 1])


def test_ceil_ignores_float_noise():
    assert int(C.ceil_score(2.0 + 1e-9)) == 2
    assert int(C.ceil_score(2.01)) == 3


@pytest.mark.parametrize("bad,match", [
    ({"visibility": 11}, r"visibility.*11"),
    ({"visibility": 5, "fog": -1}, r"fog.*-1"),
    ({"visibility": 5, "rain": float("nan")}, r"rain.*nan"),
    ({"visibility": 5, "fogg": 1}, r"fogg"),
    ({"fog": 1}, r"visibility"),
])
def test_bad_inputs_name_factor_and_value(bad, match):
    with pytest.raises(ValueError, match=match):
        C.confidence_scores(bad)


def test_negative_weight_rejected():
    with pytest.raises(ValueError, match=r"blur_day.*-1"):
        C.confidence_scores({"visibility": 5, "blur_day": 1}, weights={"blur_day": -1})
    with pytest.raises(ValueError, match="variant"):
        C.confidence_scores({"visibility": 5}, variant="bogus")


def test_factor_set_drops_irrelevant_terms():
    scores = {"visibility": 9, "blur_day": 2, "rain": 5, "occlusion": 2}
    assert float(C.confidence_scores(scores)["penalty"]) == pytest.approx(1.8)
    assert float(C.confidence_scores(scores, factor_set="clear_day")["penalty"]) == pytest.approx(0.8)


score = st.floats(0, 10, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(s_l=st.integers(0, 10), sev=st.lists(score, min_size=10, max_size=10))
def test_properties(s_l, sev):
    from cleanmap_train.factors import SEVERITY_KEYS
    scores = dict(zip(SEVERITY_KEYS, sev, strict=True), visibility=s_l)
    paper = C.confidence_scores(scores)
    clamped = C.confidence_scores(scores, variant="clamped")
    for v in (paper["gcs"], paper["dpcs"], clamped["gcs"], clamped["dpcs"]):
        assert np.isfinite(v)
    # DPCS = GCS outside the 5..7 plateau; above 7 only while P <= S_L, because the paper's
    # S_L > 7 branch is S_L - P without |.| (it goes negative when P > S_L, GCS does not)
    if s_l < 5 or (s_l > 7 and float(paper["penalty"]) <= s_l):
        assert float(paper["dpcs"]) == pytest.approx(float(paper["gcs"]))
    if s_l > 7 and float(paper["penalty"]) > s_l:
        assert float(paper["dpcs"]) < 0 < float(paper["gcs"])
    for v in (clamped["gcs"], clamped["dpcs"]):
        assert 0.0 <= float(v) <= s_l * 1.0 + 1e-12
