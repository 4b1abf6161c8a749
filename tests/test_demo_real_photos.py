"""The demo's real-photo report: the pairwise ordering on hand-made rows (exact counts), the copy
plan, bad settings, and the stage end to end on a tiny random model over held-out photos."""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

from cleanmap_train.config import ConfigError, from_dict
from cleanmap_train.data.real_split import heldout_photos, load_real_split
from cleanmap_train.demo import DemoConfig, StageContext, load_demo_config
from cleanmap_train.demo.real_ordering import (
    Copy,
    ordering_report,
    pairwise_order,
    row_measures,
    same_photo_order,
)
from cleanmap_train.demo.real_photos import (
    check_degradations,
    copy_plan,
    orderings,
    select_photos,
    stage_real_photos,
)

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

CLEAR = {"a": 7.0, "b": 5.0, "c": 3.0}
COPIES = [Copy("fog/s3/a", "a", "fog", 3), Copy("fog/s3/b", "b", "fog", 3), Copy("rain/s3/c", "c", "rain", 3),
          Copy("fog/s9/a", "a", "fog", 9), Copy("rain/s9/b", "b", "rain", 9)]
DEGRADED = {"fog/s3/a": 6.0, "fog/s3/b": 5.0, "rain/s3/c": 4.0, "fog/s9/a": 1.0, "rain/s9/b": 5.0}


def counts(cell):
    return cell["ordered"], cell["tied"], cell["reversed"], cell["n_pairs"]


def test_pairwise_counts_on_hand_made_values():
    # clear 7, 5, 3 against degraded 6, 5: 7>6, 7>5 ordered; 5=5 tied; 5<6, 3<6, 3<5 reversed
    p = pairwise_order([7, 5, 3], [6, 5])
    assert counts(p) == (2, 1, 3, 6)
    assert p["share_ordered"] == pytest.approx(2 / 6) and p["share_tied"] == pytest.approx(1 / 6)
    assert p["concordance"] == pytest.approx(2.5 / 6)
    s = same_photo_order([(7, 6), (5, 5), (3, 4)])
    assert counts(s) == (1, 1, 1, 3) and s["concordance"] == pytest.approx(0.5)
    assert pairwise_order([], [1])["share_ordered"] is None


def test_ordering_report_pools_by_severity_and_degradation():
    rep = ordering_report(CLEAR, DEGRADED, COPIES)
    o = rep["overall"]
    # 7 beats all five copies; 5 beats 4 and 1, ties 5 twice, loses to 6; 3 beats 1 only
    assert counts(o["all_pairs"]) == (8, 2, 5, 15) and o["all_pairs"]["concordance"] == pytest.approx(0.6)
    assert counts(o["same_photo"]) == (2, 2, 1, 5) and o["n_copies"] == 5
    assert list(rep["by_severity"]) == ["3", "9"]
    s3, s9 = rep["by_severity"]["3"], rep["by_severity"]["9"]
    assert counts(s3["overall"]["all_pairs"]) == (4, 1, 4, 9) and counts(s9["overall"]["all_pairs"]) == (4, 1, 1, 6)
    assert counts(s3["by_degradation"]["fog"]["all_pairs"]) == (2, 1, 3, 6)
    assert counts(s3["by_degradation"]["rain"]["all_pairs"]) == (2, 0, 1, 3)
    assert counts(s3["by_degradation"]["rain"]["same_photo"]) == (0, 0, 1, 1)
    assert counts(s9["by_degradation"]["rain"]["same_photo"]) == (0, 1, 0, 1)
    assert counts(rep["by_degradation"]["fog"]["all_pairs"]) == (5, 1, 3, 9)
    assert counts(rep["by_degradation"]["fog"]["same_photo"]) == (2, 1, 0, 3)
    assert counts(rep["by_degradation"]["rain"]["all_pairs"]) == (3, 1, 2, 6)
    with pytest.raises(ValueError, match="no value for 1 image"):
        ordering_report(CLEAR, {k: v for k, v in DEGRADED.items() if k != "fog/s9/a"}, COPIES)


def test_both_visibility_measures_are_read_from_rows():
    dist = [0.0] * 11
    dist[6], dist[8] = 0.5, 0.5
    m = row_measures({"visibility": 4, "distributions": {"visibility": dist}})
    assert m == {"s_l": 4.0, "expected_visibility": pytest.approx(7.0)}
    assert row_measures({"visibility": 4})["expected_visibility"] is None
    # E[S] orders what the integer S_L ties: 6.0 vs 5.5 with the same S_L 6
    clear = {"a": {"visibility": 6, "distributions": {"visibility": [0] * 6 + [1.0] + [0] * 4}}}
    half = [0] * 5 + [0.5, 0.5] + [0] * 4
    copies = {"fog/s3/a": {"visibility": 6, "distributions": {"visibility": half}}}
    out = orderings(clear, copies, [Copy("fog/s3/a", "a", "fog", 3)])
    assert counts(out["s_l"]["overall"]["all_pairs"]) == (0, 1, 0, 1)
    assert counts(out["expected_visibility"]["overall"]["all_pairs"]) == (1, 0, 0, 1)
    assert list(orderings({"a": {"visibility": 6}}, {"fog/s3/a": {"visibility": 2}},
                          [Copy("fog/s3/a", "a", "fog", 3)])) == ["s_l"]


def test_copy_plan_rotates_severities_and_photos_are_spread():
    plan = copy_plan(3, ["night", "fog"], [3, 9], 1)
    assert plan == [(0, 0, 0, 3), (0, 1, 0, 9), (1, 0, 0, 9), (1, 1, 0, 3), (2, 0, 0, 3), (2, 1, 0, 9)]
    full = copy_plan(2, ["fog"], [3, 4, 5], 3)
    assert [p[3] for p in full] == [3, 4, 5, 4, 5, 3]  # copies = len(severities): every severity of every photo
    held = heldout_photos()
    # one photo of each camera, in split order
    assert [p.id for p in select_photos(held, 3)] == [held[0].id, held[86].id, held[92].id]
    assert select_photos(held, None) == held and select_photos(held, 100) == held


def test_bad_degradation_settings_are_refused():
    with pytest.raises(ValueError, match="real.degradations.smog: unknown degradation operator 'smog'"):
        check_degradations({"smog": {"operator": "smog"}})
    with pytest.raises(ValueError, match=r"real.degradations.fog: operator fog takes no option\(s\) \['mode'\]"):
        check_degradations({"fog": {"operator": "fog", "mode": "over_exposure"}})
    assert check_degradations({"glare": {"operator": "illumination", "mode": "over_exposure"}}) == {
        "glare": ("illumination", {"mode": "over_exposure"})}
    for override, message in (("real.severities=[3, 12]", "severity 12 outside 1..10"),
                              ("real.severities=[3, 3]", "lists a severity twice"),
                              ("real.copies_per_degradation=6", r"copies_per_degradation must be in 1..5"),
                              ("real.degradations={fog: {mode: x}}", "give the operator"),
                              ("real.max_photos=0", "max_photos must be >= 1")):
        with pytest.raises(ConfigError, match=message):
            load_demo_config(overrides=[override])


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """The stage on 7 held-out photos x (fog, glare) at severities 3 and 9, with a tiny random model."""
    import torch

    from cleanmap_train.model import CleanMapModel, load_architecture
    from cleanmap_train.scoring import ScoringConfig

    out = tmp_path_factory.mktemp("real") / "run"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small ops: one thread is as fast and does not spin on a shared machine
    torch.manual_seed(0)
    model = CleanMapModel.from_config(load_architecture("tiny"), init="random").eval()
    model.save_pretrained(out / "model", include_base=True)
    ScoringConfig(factors_set=("visibility",), lane_clarity_logit="log_odds").save(out / "model")  # 2 prompts
    config = from_dict(DemoConfig, {"score": {"batch_size": 16}, "real": {
        "max_photos": 7, "severities": [3, 9], "max_side": 160, "figure_columns": 3,
        "degradations": {"fog": {"operator": "fog"},
                         "glare": {"operator": "illumination", "mode": "over_exposure"}}}})
    log = io.StringIO()
    try:
        result = stage_real_photos(StageContext(out, config, log=log))
    finally:
        torch.set_num_threads(threads)
    return out, result, log.getvalue()


@pytest.mark.slow
def test_stage_scores_held_out_photos_only_and_reports_exact_orderings(real_run):
    out, result, log = real_run
    rep = json.loads((out / "real_photos" / "report.json").read_text())
    held = [p.id for p in select_photos(heldout_photos(), 7)]
    assert [p["id"] for p in rep["photos"]] == held and held[-1] == "udacity_highway/straight_lines1.jpg"
    assert not set(held) & {p.id for p in load_real_split().train}
    assert "held-out side of its fixed split" in rep["data"] and "cracks_potholes_br: 5" in rep["data"]
    assert rep["folders_used"] == {"cracks_potholes_br": 5, "tusimple_lanenet": 1, "udacity_highway": 1}
    assert rep["scorer"] == {"visibility_route": "c_l", "lane_clarity_logit": "log_odds"}
    # photo i, degradation j: severity [3, 9][(i + j) % 2]
    assert [(c["degradation"], c["severity"]) for c in rep["copies"][:4]] == [("fog", 3), ("glare", 9),
                                                                              ("fog", 9), ("glare", 3)]
    clear, deg = ({r["id"]: r for r in map(json.loads, (out / "scores" / name).read_text().splitlines())}
                  for name in ("real.jsonl", "real_degraded.jsonl"))
    assert sorted(clear) == sorted(held) and len(deg) == 14
    # the report's counts are those of the scored rows, pair by pair
    s_clear = np.array([clear[i]["visibility"] for i in held], float)
    s_deg = np.array([deg[c["id"]]["visibility"] for c in rep["copies"]], float)
    diff = s_clear[:, None] - s_deg[None, :]
    a = rep["ordering"]["s_l"]["overall"]["all_pairs"]
    assert (a["n_pairs"], a["ordered"], a["tied"]) == (98, int((diff > 0).sum()), int((diff == 0).sum()))
    e_clear = {i: row_measures(clear[i])["expected_visibility"] for i in held}
    same = sum(e_clear[c["photo"]] > row_measures(deg[c["id"]])["expected_visibility"] for c in rep["copies"])
    assert rep["ordering"]["expected_visibility"]["overall"]["same_photo"]["ordered"] == same
    fog9 = [c for c in rep["copies"] if c["id"].startswith("fog/s9/")]
    cell = rep["ordering"]["s_l"]["by_severity"]["9"]["by_degradation"]["fog"]["all_pairs"]
    assert cell["n_pairs"] == 7 * len(fog9) == 21
    assert rep["target"] == 0.9 and rep["target_met"]["s_l"]["overall"] == (a["share_ordered"] >= 0.9)
    mod = rep["ordering"]["s_l"]["moderate"]["all_pairs"]  # severity 3 only: half the copies
    assert mod == rep["ordering"]["s_l"]["by_severity"]["3"]["overall"]["all_pairs"] and mod["n_pairs"] == 49
    assert rep["target_met"]["s_l"]["moderate"] == (mod["share_ordered"] >= 0.9)
    # what the demo README reads
    assert result["n_photos"] == 7 and result["n_degraded"] == 14 and result["comparison"]["n_pairs"] == 14
    assert set(result["ordering"]["s_l"]["by_severity"]) == {"3", "9"}
    assert f"clear photo higher in {a['ordered']} of 98 pairs" in log
    md = (out / "real_photos" / "report.md").read_text()
    assert "| 9 | " in md and "Same-photo pairs" in md and "held-out side" in md
    assert f"Moderate severities (3-6) pooled: {mod['ordered']} of 49 pairs ordered" in md
    # the measured checks: the 6 photos with a paint mask and their 12 copies, labelled at the input side
    from cleanmap_train.model import load_architecture

    m = rep["measured"]
    assert m["input_size"] == load_architecture("tiny").vision.image_size == 112
    assert m["n_labelled"] == 18 and len(m["labels"]) == 18
    assert "udacity_highway/straight_lines1.jpg" not in m["labels"]  # no mask: no measured label
    pairs = m["pairs"]["s_l"]["overall"]
    assert pairs["n_pairs"] + pairs["n_below_margin"] == 12
    cf = m["counterfactual"]
    assert cf["s_l"]["contrast_kept"]["n"] == 7 and cf["s_l"]["paint_removed"]["n"] == 6
    assert cf["measured"]["paint_removed"]["lower"] >= 5 / 6  # the measure itself loses the paint
    assert set(m["srcc"]["peers"]) == {"rms_contrast", "sharpness", "brightness_negated"} and m["srcc"]["n"] == 18
    cf_rows = (out / "scores" / "real_counterfactual.jsonl").read_text().splitlines()
    assert len(cf_rows) == 13
    assert result["measured"]["pairs"]["s_l"]["n_pairs"] == pairs["n_pairs"]
    assert "## Pairs ordered as their measured visibility" in md and "## Counterfactual checks" in md
    for f in ("photos.png", "examples.png", "clear/udacity_highway__straight_lines1.png",
              "degraded/glare/s9/udacity_highway__straight_lines1.png",
              "degraded/fog/s3/udacity_highway__straight_lines1.png"):
        assert (out / "real_photos" / f).stat().st_size > 0, f


def test_measured_pairs_follow_the_measured_labels():
    from cleanmap_train.demo.real_checks import measured_pairs

    copies = [Copy("fog/s3/a", "a", "fog", 3), Copy("fog/s9/a", "a", "fog", 9), Copy("glare/s3/b", "b", "glare", 3)]
    labels = {"a": 9, "fog/s3/a": 8, "fog/s9/a": 2, "b": 9, "glare/s3/b": 5}
    values = {"s_l": {"a": 6.0, "fog/s3/a": 7.0, "fog/s9/a": 6.0, "b": 5.0, "glare/s3/b": 6.0}}
    rep = measured_pairs(labels, values, copies)["s_l"]
    # a vs fog/s3/a differ by 1: left out; a vs fog/s9/a tied; b vs glare/s3/b reversed
    o = rep["overall"]
    assert (o["n_pairs"], o["ordered"], o["tied"], o["reversed"], o["n_below_margin"]) == (2, 0, 1, 1, 1)
    assert rep["by_degradation"]["glare"]["reversed"] == 1 and rep["cells"]["fog"]["3"]["n_pairs"] == 0
    # every two images of a photo: (a, s3) out, (a, s9) tied, (s3, s9) ordered, (b, glare) reversed
    w = rep["within_photo"]
    assert (w["n_pairs"], w["ordered"], w["tied"], w["reversed"]) == (3, 1, 1, 1)
