import json

import datasets
import numpy as np
import pytest
from eval_rows import make_rows

from cleanmap_train.evaluation import (
    SYNTHETIC_NOTE,
    benchmark_report,
    describe_labels,
    human_rows_from_labels,
)


def _dataset(human, source="synthetic", rng=None):
    cols = {k: [h.get(k) for h in human] for k in ("visibility", "blur_day", "occlusion", "degradation")}
    images = [np.zeros((4, 4, 3), dtype=np.uint8) if rng is None else
              rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in human]
    features = datasets.Features({"id": datasets.Value("string"), "image": datasets.Image(),
                                  "source": datasets.Value("string"),
                                  **{k: datasets.Value("int8") for k in cols}})
    return datasets.Dataset.from_dict({"id": [h["id"] for h in human], "image": images,
                                       "source": [source] * len(human), **cols}, features=features)


def test_labels_to_human_rows_and_synthetic_statement():
    _, human = make_rows(n=6, seed=1)
    human[2]["visibility"] = None
    rows, summary = human_rows_from_labels(_dataset(human))
    assert [r["id"] for r in rows] == ["img000", "img001", "img003", "img004", "img005"]
    assert rows[0]["factors"] == {k: human[0][k] for k in ("blur_day", "occlusion", "degradation", "visibility")}
    assert summary["ids_without_visibility"] == ["img002"] and summary["sources"] == {"synthetic": 5}
    text = describe_labels(summary)
    assert SYNTHETIC_NOTE in text and "not human ratings" in text and "1 rows without a visibility label" in text
    _, mixed = human_rows_from_labels([{"id": 1, "source": "tusimple", "visibility": 9},
                                       {"id": 2, "source": "synthetic", "visibility": 3}])
    text = describe_labels(mixed)
    assert "1 rows with source 'synthetic' (oracle labels" in text and "source 'tusimple' (labels imported" in text


def test_benchmark_report_writes_everything_and_states_data(tmp_path):
    pred, human = make_rows(n=30, seed=9)
    pred_file = tmp_path / "predictions.jsonl"
    pred_file.write_text("".join(json.dumps(r) + "\n" for r in pred))
    report, paths = benchmark_report(_dataset(human), pred_file, tmp_path / "out", dataset_name="heldout_synth",
                                     model_name="runs/tiny", n_resamples=100)
    assert report["data"].startswith("model runs/tiny scored held-out dataset heldout_synth (30 rows); "
                                     f"human side: {SYNTHETIC_NOTE}")
    assert report["n"] == 30 and report["n_unmatched"] == 0
    assert report["human_confidence"]["n_from_factor_gcs"] == 30
    body = json.loads(paths["json"].read_text())
    assert body["labels"]["sources"] == {"synthetic": 30} and SYNTHETIC_NOTE in body["data"]
    assert {"histograms", "scatter", "factor_errors"} <= set(paths)
    assert report["gcs"]["srcc"] == pytest.approx(body["gcs"]["srcc"]) and report["gcs"]["srcc"] > 0.8


@pytest.mark.slow
def test_alignment_benchmark_script_with_a_tiny_random_model(tmp_path, capsys, monkeypatch):
    """The harness end to end: random tiny MLLM -> score_dataset -> report (numbers mean nothing)."""
    import runpy
    from pathlib import Path

    from cleanmap_train.model import CleanMapModel
    from cleanmap_train.model.configs import load_architecture

    monkeypatch.setenv("WANDB_MODE", "offline")
    CleanMapModel.from_config(load_architecture("tiny"), init="random").save_pretrained(tmp_path / "model")
    _, human = make_rows(n=4, seed=11)
    ds = _dataset(human, rng=np.random.default_rng(0))
    ds.save_to_disk(str(tmp_path / "heldout"))
    out = tmp_path / "out"
    out.mkdir()
    # predictions of an earlier model in the same folder must not leak into this run
    (out / "predictions.jsonl").write_text(json.dumps({"id": "stale", "gcs": 1, "dpcs": 1}) + "\n")
    script = Path(__file__).resolve().parents[2] / "eval" / "alignment_benchmark.py"
    harness = runpy.run_path(str(script), run_name="alignment_benchmark")
    argv = ["--model", str(tmp_path / "model"), "--data", str(tmp_path / "heldout"), "--out", str(out),
            "--bootstrap-resamples", "50", "--batch-size", "4"]
    assert harness["main"](argv) == 0
    printed = capsys.readouterr().out
    assert "| mean_ratio_accuracy (paper's 'accuracy') |" in printed and SYNTHETIC_NOTE in printed
    body = json.loads((out / "report.json").read_text())
    assert body["n"] == 4 and body["n_unmatched"] == 0 and body["n_pred_errors"] == 0
    assert body["human_confidence"]["factor_set"] == "all" and body["human_confidence"]["n_from_factor_gcs"] == 4
    preds = [json.loads(line) for line in (out / "predictions.jsonl").read_text().splitlines()]
    assert [p["id"] for p in preds] == [h["id"] for h in human]
    assert body["gcs"]["mean_pred"] == pytest.approx(np.mean([p["gcs"] for p in preds]))
    assert (out / "histograms.png").is_file() and (out / "report.md").is_file()
