"""The demo's CULane checks: the day/night categorical report on constructed scores (exact AUROC),
the lane-count references, and both checks end to end on a tiny random model over the held-out frames."""

from __future__ import annotations

import io
import json
import os

import pytest

from cleanmap_train.data.culane_clips import culane_rows, load_culane_split
from cleanmap_train.data.photos import PhotoError
from cleanmap_train.demo.culane_stage import (
    acdc_frames,
    adverse_report,
    culane_training_rows,
    day_night_categories,
    day_night_report,
    frame_paint,
    lane_question_references,
    stage_culane,
)

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


def _pred(i, dpcs, visibility, illumination):
    return {"id": i, "dpcs": dpcs, "gcs": dpcs, "factors": {"illumination": illumination, "visibility": visibility}}


def test_day_night_auroc_on_separating_and_constant_scores():
    cats = day_night_categories()
    assert sorted(set(cats.values())) == ["day", "night"]
    night = {i for i, c in cats.items() if c == "night"}
    # day frames clearer on every score (illumination is a severity: higher = darker)
    sep = [_pred(i, 2.0 if i in night else 8.0, 1 if i in night else 9, 8 if i in night else 1) for i in cats]
    rep = day_night_report(sep, cats)
    assert rep["headline"] == {"illumination": 1.0, "visibility": 1.0, "dpcs": 1.0}
    assert rep["counts"] == {"day": 30, "night": 10}
    flat = day_night_report([_pred(i, 5.0, 5, 5) for i in cats], cats)
    assert flat["headline"] == {"illumination": 0.5, "visibility": 0.5, "dpcs": 0.5}
    # wrong way round: night clearer
    rev = day_night_report([_pred(i, 8.0 if i in night else 2.0, 5, 5) for i in cats], cats)
    assert rev["headline"]["dpcs"] == 0.0


def test_lane_count_reference_is_the_visible_annotated_lines():
    ds = culane_rows(load_culane_split().heldout[:4]).remove_columns("image")
    refs = lane_question_references(ds)
    from cleanmap_train.data.lane_annotations import parse_lanes

    for ref, row in zip(refs, ds, strict=True):
        assert ref["answers"]["lane_count"] == str(sum(bool(ln.visible) for ln in parse_lanes(row["lanes"]).lines))
    assert len(culane_training_rows(32)) == 25


def test_acdc_frames_are_read_by_condition_folder(tmp_path):
    frames = acdc_frames()
    assert len(frames) == 12 and {k.split("/")[0] for k in frames} == {"acdc_fog", "acdc_night", "acdc_rain", "acdc_snow"}
    assert all(p.is_file() for p in frames.values())
    (tmp_path / "fog").mkdir()
    (tmp_path / "fog" / "a.png").write_bytes(b"")
    with pytest.raises(PhotoError, match=r"night: no such folder of ACDC night frames"):
        acdc_frames(tmp_path)
    for c in ("night", "rain", "snow"):
        (tmp_path / c).mkdir()
    with pytest.raises(PhotoError, match=r"night: no frames"):
        acdc_frames(tmp_path)


def test_adverse_report_auroc_of_day_frames_against_each_condition():
    day = [_pred(f"d{i}", 8.0, 8, 1) for i in range(4)]
    acdc = [_pred("acdc_fog/a", 2.0, 2, 6), _pred("acdc_fog/b", 9.0, 9, 0),   # one fog frame scores above the days
            _pred("acdc_night/a", 1.0, 1, 9), _pred("acdc_night/b", 8.0, 8, 1)]  # one night frame ties them
    rep = adverse_report(day + [_pred("other", 0.0, 0, 0)], acdc, {p["id"] for p in day})
    assert rep["counts"] == {"acdc_fog": 2, "acdc_night": 2, "day": 4}
    assert rep["headline"]["visibility"] == {"adverse": pytest.approx((4 + 0 + 4 + 2) / 16),
                                             "acdc_fog": 0.5, "acdc_night": 0.75}
    assert rep["headline"]["illumination"]["acdc_night"] == 0.75  # a severity: negated, ties count half


def test_frame_paint_finds_the_paint_inside_the_lines():
    import numpy as np

    img = np.full((60, 120, 3), 70, np.uint8)
    img[:, 40:43] = 230  # a bright line 3 px wide
    paint = frame_paint(img, [[(41.0, 5.0), (41.0, 55.0)]])
    assert paint is not None and paint[:, 40:43].mean() > 0.8 and not paint[:, :35].any()
    assert frame_paint(img, [[(100.0, 5.0), (100.0, 55.0)]]) is None  # no paint along that line
    assert frame_paint(img, []) is None


@pytest.mark.slow
def test_stage_culane_on_a_tiny_model(tmp_path):
    import torch

    from cleanmap_train.demo import DemoConfig, StageContext
    from cleanmap_train.model import CleanMapModel, load_architecture
    from cleanmap_train.scoring import ScoringConfig

    out = tmp_path / "run"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = CleanMapModel.from_config(load_architecture("tiny"), init="random").eval()
    model.save_pretrained(out / "model", include_base=True)
    ScoringConfig(factors_set=("illumination", "visibility"), lane_clarity_logit="log_odds").save(out / "model")
    try:
        result = stage_culane(StageContext(out, DemoConfig(), log=io.StringIO()))
    finally:
        torch.set_num_threads(threads)
    lq = json.loads((out / "culane" / "lane_questions" / "lane_questions.json").read_text())
    assert lq["n_images"] == 40 and lq["headline"]["n"] == 40
    assert sum(lq["headline"]["reference_counts"].values()) == 40
    assert 0 <= lq["headline"]["accuracy"] <= 1 and lq["headline"]["majority_accuracy"] >= 0.25
    dn = json.loads((out / "culane" / "day_night" / "categorical.json").read_text())
    assert dn["counts"] == {"day": 30, "night": 10} and dn["reference"] == "day"
    assert set(result["day_night"]) == {"illumination", "visibility", "dpcs"}
    assert all(0 <= v <= 1 for v in result["day_night"].values())
    held = {f.id for f in load_culane_split().heldout}
    scored = {json.loads(x)["id"] for x in (out / "culane" / "day_night" / "scores.jsonl").read_text().splitlines()}
    assert scored == held
    # the ACDC frames against the day frames, and the counterfactual edits of every held-out frame
    cond = json.loads((out / "culane" / "conditions" / "categorical.json").read_text())
    assert cond["counts"] == {"acdc_fog": 3, "acdc_night": 3, "acdc_rain": 3, "acdc_snow": 3, "day": 30}
    assert set(result["adverse"]["visibility"]) == {"adverse", "acdc_fog", "acdc_night", "acdc_rain", "acdc_snow"}
    cf = json.loads((out / "culane" / "counterfactual" / "counterfactual.json").read_text())
    assert cf["n_frames"] == 40 and cf["s_l"]["contrast_kept"]["n"] == 40
    assert cf["s_l"]["paint_removed"]["n"] == cf["n_with_paint"] >= 20
    assert cf["measured"]["paint_removed"]["lower"] >= 0.8  # 32 of 37 frames at 112 px: thin far paint is 0 already
    assert set(result["counterfactual"]) == {"s_l", "expected_visibility", "measured"}
