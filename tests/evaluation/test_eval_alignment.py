import json

import numpy as np
import pytest
from eval_rows import make_rows

from cleanmap_train.confidence import confidence_scores
from cleanmap_train.evaluation import BIN_LABELS, EvaluationInputError, alignment_report, human_confidences
from cleanmap_train.evaluation.io import parse_human_row
from cleanmap_train.paper_reference import TABLE1_EXAMPLES

KEYS = ("mean_pred", "mean_human", "mean_ratio_accuracy", "mae", "rmse", "srcc", "plcc", "krcc",
        "within_1", "kappa", "histogram")


def _report(pred, human, **kw):
    kw.setdefault("n_resamples", 200)
    return alignment_report(pred, human, data_description="constructed test rows", **kw)


def test_paper_aggregates_reproduced_from_constructed_rows():
    human = [{"id": i, "confidence": c} for i, c in enumerate([8.0, 9.2, 8.6, 8.6])]
    gcs, dpcs = [5.0, 6.4, 5.2, 6.2], [7.0, 7.6, 6.9, 7.7]
    pred = [{"id": i, "gcs": g, "dpcs": d} for i, (g, d) in enumerate(zip(gcs, dpcs, strict=True))]
    r = _report(pred, human)
    assert r["gcs"]["mean_human"] == pytest.approx(8.6) and r["gcs"]["mean_pred"] == pytest.approx(5.7)
    assert round(r["gcs"]["mean_ratio_accuracy"], 4) == 0.6628
    assert round(r["dpcs"]["mean_ratio_accuracy"], 4) == 0.8488
    assert r["paper_reference"]["accuracy_dpcs"] == 0.8488 and "not computed from this data" in r["paper_reference"]["note"]
    for key in ("gcs", "dpcs"):
        assert set(KEYS) <= set(r[key]) and list(r[key]["histogram"]) == list(BIN_LABELS)
    assert r["gcs"]["histogram"] == {"0-2": 0, "2-5": 0, "5-8": 4, "8-10": 0}
    assert r["human"]["histogram"] == {"0-2": 0, "2-5": 0, "5-8": 0, "8-10": 4}  # 8.0 is in [8, 10]


def test_human_gcs_from_factor_scores_is_the_papers_gcs():
    humans = [ex for ex in TABLE1_EXAMPLES if "(human)" in ex["name"]]
    rows = [parse_human_row({"id": i, **ex["scores"]}, f"row {i}") for i, ex in enumerate(humans)]
    values, prov = human_confidences(rows)
    assert values == pytest.approx([7.0, 8.0])  # the paper's human GCS of images 2 and 3
    assert prov["n_from_factor_gcs"] == 2 and prov["variant"] == "paper"
    # context subset: snow/rain not in clear_day -> P = 0.2*(2+1) = 0.6 and 0.2*(1+2) = 0.6
    values, _ = human_confidences(rows, factor_set="clear_day")
    assert values == pytest.approx([7.4, 8.4])


def test_metrics_on_joined_rows(rows):
    pred, human = rows
    r = _report(pred, human)
    hv = np.array([float(confidence_scores({k: v for k, v in h.items() if k != "id"})["gcs"]) for h in human])
    gv = np.array([p["gcs"] for p in pred])
    assert r["n"] == 60 and r["n_unmatched"] == 0
    assert r["gcs"]["mae"] == pytest.approx(np.abs(gv - hv).mean(), abs=1e-12)
    assert r["human"]["mean"] == pytest.approx(hv.mean(), abs=1e-12)
    lo, hi = r["gcs"]["srcc_ci"]
    assert lo < r["gcs"]["srcc"] < hi and r["gcs"]["srcc"] > 0.8
    pf = r["per_factor"]
    assert set(pf) == {"visibility", "blur_day", "occlusion", "degradation"}
    assert pf["occlusion"]["mae"] == 0.0 and pf["occlusion"]["srcc"] == pytest.approx(1.0)
    vis = np.array([p["factors"]["visibility"] - h["visibility"] for p, h in zip(pred, human, strict=True)])
    assert pf["visibility"]["mae"] == pytest.approx(np.abs(vis).mean()) and pf["visibility"]["n"] == 60
    assert sum(r["gcs"]["histogram"].values()) + sum(r["gcs"]["out_of_range"].values()) == 60


def test_unmatched_ids_and_error_rows_are_counted_and_listed():
    pred, human = make_rows(n=20, seed=2)
    pred = pred[:15] + [{"id": "extra1", "gcs": 3, "dpcs": 3}, {"id": "img016", "error": "corrupt JPEG"},
                        {"id": "broken", "error": "file missing"}]
    human = human + [{"id": "h_only", "confidence": 4}]
    r = _report(pred, human)
    assert r["n"] == 15
    assert r["unmatched"]["pred_only"] == ["extra1"]
    assert r["unmatched"]["human_only"] == ["img015", "img017", "img018", "img019", "h_only"]
    assert r["n_unmatched"] == 6 and r["n_pred_errors"] == 2
    assert [(e["id"], e["has_human"]) for e in r["pred_errors"]] == [("img016", True), ("broken", False)]
    # nothing vanishes: every row is evaluated, unmatched or an error
    assert r["n_pred_rows"] == r["n"] + len(r["unmatched"]["pred_only"]) + r["n_pred_errors"] == 18
    assert r["n_human_rows"] == r["n"] + len(r["unmatched"]["human_only"]) + 1 == 21


def test_no_overlap_is_an_error_naming_both_inputs():
    with pytest.raises(EvaluationInputError, match=r"no id is in both preds.jsonl .* and humans.csv"):
        _report([{"id": "a", "gcs": 1, "dpcs": 1}], [{"id": "b", "confidence": 1}],
                pred_name="preds.jsonl", human_name="humans.csv")


def test_malformed_plain_rows_name_the_row():
    with pytest.raises(EvaluationInputError, match=r"human row 2: confidence = 12 is outside"):
        _report([{"id": "a", "gcs": 1, "dpcs": 1}], [{"id": "a", "confidence": 1}, {"id": "b", "confidence": 12}])
    with pytest.raises(ValueError, match="data_description"):
        alignment_report([{"id": "a", "gcs": 1, "dpcs": 1}], [{"id": "a", "confidence": 1}], data_description=" ")


def test_constant_prediction_report_nulls_with_reasons_and_valid_json():
    rng = np.random.default_rng(5)
    hv = rng.uniform(7.6, 9.6, 50)
    hv = hv - hv.mean() + 8.6
    human = [{"id": i, "confidence": float(v)} for i, v in enumerate(hv)]
    pred = [{"id": i, "gcs": 5.7, "dpcs": 7.3} for i in range(50)]
    r = _report(pred, human)
    d = r["dpcs"]
    assert round(d["mean_ratio_accuracy"], 4) == 0.8488
    assert d["srcc"] is None and d["plcc"] is None and d["krcc"] is None and d["srcc_ci"] is None
    assert "model scores are constant (all 7.3)" in d["undefined"]["srcc"]
    assert d["mae"] > 0.5 and d["mae_ci"] is not None
    json.dumps(r, allow_nan=False)  # null, never NaN
    assert r["per_factor"] == {} and "per_factor_note" in r


def test_data_field_names_description_and_files(rows):
    pred, human = rows
    r = _report(pred, human, pred_name="scores.jsonl", human_name="ratings.csv")
    assert r["data"] == "constructed test rows | predictions: scores.jsonl | human: ratings.csv"
    assert r["pred_file"] == "scores.jsonl" and r["human_file"] == "ratings.csv"
