"""The Scorer on the tiny MLLM: equality with plain forwards, distributions, "1" vs "10", rows."""

import numpy as np
import pytest
import torch

from cleanmap_train import confidence as conf
from cleanmap_train.factors import FACTOR_KEYS, FACTORS, LANE_CLARITY_PROMPT
from cleanmap_train.scoring import Scorer, ScoringConfig
from cleanmap_train.scoring.baselines import first_token_logits, teacher_forced_log_probs

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scorer(model):
    return Scorer(model, ScoringConfig(batch_size=4, device="cpu"))


def test_prefix_cached_equals_plain_per_prompt_forward(scorer, model, road_images):
    px = scorer.pixel_values(road_images[:2])
    seq_lp, clear = scorer.answer_log_probs(px)
    for key in ("degradation", "visibility"):  # the plain path costs one forward per answer
        ref = teacher_forced_log_probs(model, px, FACTORS[key].prompt)
        assert torch.allclose(seq_lp[key], ref, atol=1e-5), (key, (seq_lp[key] - ref).abs().max())
        assert torch.allclose(conf.score_distribution(seq_lp[key]), conf.score_distribution(ref), atol=1e-5)
    with torch.inference_mode():
        batch = model.build_inputs(px, [LANE_CLARITY_PROMPT] * 2)
        logits = model.llm(inputs_embeds=batch["inputs_embeds"], attention_mask=batch["attention_mask"],
                           position_ids=batch["position_ids"]).logits[:, -1]
    clear_id = model.tokenizer.convert_tokens_to_ids("clear")
    assert torch.allclose(clear, logits[:, clear_id], atol=1e-5)


def test_distributions_sum_to_one_and_rows_are_consistent(scorer, road_images):
    probs, c_l = scorer.distributions(scorer.pixel_values(road_images))
    assert set(probs) == set(FACTOR_KEYS)
    for p in probs.values():
        assert p.shape == (3, 11)
        np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-9)
        assert (p >= 0).all()
    rows = scorer.score_images(road_images)
    assert len(rows) == 3
    for row, cl in zip(rows, c_l, strict=True):
        assert row["c_l"] == pytest.approx(cl)
        assert row["visibility"] == row["factors"]["visibility"] == int(np.floor(10 * cl + 0.5))
        assert all(0 <= v <= 10 and isinstance(v, int) for v in row["factors"].values())
        for key, dist in row["distributions"].items():
            assert sum(dist) == pytest.approx(1.0, abs=1e-6)
            if key != "visibility":  # S_f = ceil(E[S_f] * (1 - C_L))
                e = sum(i * q for i, q in enumerate(dist))
                assert row["factors"][key] == int(np.ceil(e * (1 - cl) - 1e-6))
        want = conf.confidence_scores(row["factors"])
        assert row["gcs"] == pytest.approx(float(want["gcs"])) and row["dpcs"] == pytest.approx(float(want["dpcs"]))


def test_batching_does_not_change_scores(model, road_images):
    one = Scorer(model, ScoringConfig(factors_set="clear_day", batch_size=1, device="cpu")).score_images(road_images)
    three = Scorer(model, ScoringConfig(factors_set="clear_day", batch_size=3, device="cpu")).score_images(road_images)
    for a, b in zip(one, three, strict=True):
        assert a["factors"] == b["factors"]
        for key in a["distributions"]:
            np.testing.assert_allclose(a["distributions"][key], b["distributions"][key], atol=1e-6)


def test_answer_10_is_told_from_1(ten_model, road_images):
    """A model whose logits make "10" the answer: the first token is "1" either way."""
    s = Scorer(ten_model, ScoringConfig(factors_set="clear_day", visibility_route="distribution", device="cpu"))
    px = s.pixel_values(road_images)
    probs, c_l = s.distributions(px)
    vis = probs["visibility"]
    assert (vis.argmax(-1) == 10).all() and (vis[:, 10] > 0.9).all()
    assert (vis[:, 1] < 0.05).all()
    # the first-token reading (Q-Align's way) cannot tell them apart: "1" wins there
    first = first_token_logits(ten_model, px, FACTORS["visibility"].prompt)
    assert (first.argmax(-1) == 1).all()
    assert (c_l > 0.99).all()  # "clear" has logit 8 after the prompt
    rows = s.score_pixel_values(px)
    assert all(r["visibility"] == 10 for r in rows)  # distribution route: round(E) = 10


def test_log_odds_lane_clarity_is_clear_minus_unclear(model, road_images):
    """``lane_clarity_logit="log_odds"``: C_L = sigmoid(l_clear - l_unclear), scale-free (ours)."""
    raw = Scorer(model, ScoringConfig(batch_size=4, device="cpu"))
    odds = Scorer(model, ScoringConfig(batch_size=4, device="cpu", lane_clarity_logit="log_odds"))
    px = raw.pixel_values(road_images[:2])
    _, clear = raw.answer_log_probs(px)
    _, diff = odds.answer_log_probs(px)
    with torch.inference_mode():
        batch = model.build_inputs(px, [LANE_CLARITY_PROMPT] * 2)
        logits = model.llm(inputs_embeds=batch["inputs_embeds"], attention_mask=batch["attention_mask"],
                           position_ids=batch["position_ids"]).logits[:, -1]
    tok = model.tokenizer
    clear_id = tok.encode(" clear", add_special_tokens=False)[0] if "clear" not in tok.get_vocab() \
        else tok.convert_tokens_to_ids("clear")
    unclear_id = odds.packed.blocks[-1].unclear_token
    assert unclear_id != clear_id
    assert torch.allclose(clear, logits[:, clear_id], atol=1e-5)
    assert torch.allclose(diff, logits[:, clear_id] - logits[:, unclear_id], atol=1e-5)
    _, c_l = odds.distributions(px)
    np.testing.assert_allclose(c_l, 1 / (1 + np.exp(-diff.double().numpy())), rtol=1e-6)
    with pytest.raises(ValueError, match="lane_clarity_logit"):
        ScoringConfig(lane_clarity_logit="softmax")
