"""The demo's CULane checks: the day/night categorical report on constructed scores (exact AUROC),
the lane-count references, and both checks end to end on a tiny random model over the held-out frames."""

from __future__ import annotations

import io
import json
import os

import pytest

from cleanmap_train.data.culane_clips import culane_rows, load_culane_split
from cleanmap_train.demo.culane_stage import (
    culane_training_rows,
    day_night_categories,
    day_night_report,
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
