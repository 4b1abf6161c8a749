import json
import subprocess
import sys

import numpy as np
import pytest
from eval_rows import make_rows
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.evaluation import MEAN_RATIO_NOTE, alignment_report, write_report


def _write_jsonl(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def _check_png(path, size):
    img = Image.open(path)
    assert img.format == "PNG" and img.size == size
    px = np.asarray(img.convert("L"), dtype=float)
    assert px.std() > 10  # something is drawn, not a blank canvas
    return img


def test_write_report_files_and_pngs(tmp_path, rows):
    pred, human = rows
    report = alignment_report(pred, human, data_description="constructed rows", n_resamples=100)
    paths = write_report(report, tmp_path)
    assert set(paths) == {"json", "markdown", "per_image", "histograms", "scatter", "factor_errors"}
    _check_png(paths["histograms"], (800, 450))
    _check_png(paths["scatter"], (900, 450))
    _check_png(paths["factor_errors"], (700, int((0.45 * 4 + 1.6) * 100)))
    body = json.loads(paths["json"].read_text())
    assert "per_image" not in body and body["files"]["per_image"] == "per_image.csv"
    assert body["gcs"]["mae"] == pytest.approx(report["gcs"]["mae"]) and body["n"] == 60
    lines = paths["per_image"].read_text().splitlines()
    assert lines[0] == "id,human,gcs,dpcs" and len(lines) == 61
    md = paths["markdown"].read_text()
    assert MEAN_RATIO_NOTE in md and "does not measure per-image agreement" in md
    assert "**Data:** constructed rows" in md and "| 0-2 |" in md and "| blur_day | 60 |" in md


def test_no_factor_scores_no_factor_plot(tmp_path):
    pred = [{"id": i, "gcs": g, "dpcs": g + 1} for i, g in enumerate([2.0, 4.0, 6.0, 8.0])]
    human = [{"id": i, "confidence": c} for i, c in enumerate([3.0, 4.0, 7.0, 9.0])]
    paths = write_report(alignment_report(pred, human, data_description="four rows", n_resamples=50), tmp_path)
    assert "factor_errors" not in paths and not (tmp_path / "factor_errors.png").exists()
    assert "no factor is scored on both sides" in paths["markdown"].read_text()


def test_cli_eval_alignment_end_to_end(tmp_path, capsys):
    pred, human = make_rows(n=40, seed=8)
    pred.append({"id": "bad_image", "error": "cannot decode"})
    p = _write_jsonl(tmp_path / "preds.jsonl", pred)
    h = tmp_path / "human.csv"
    cols = ["id", "visibility", "blur_day", "occlusion", "degradation"]
    h.write_text(",".join(cols) + "\n" + "".join(",".join(str(r[c]) for c in cols) + "\n" for r in human[:38])
                 + "only_human,9,0,0,0\n")
    out = tmp_path / "report"
    assert main(["eval", "alignment", "--pred", str(p), "--human", str(h), "--out", str(out),
                 "--data-description", "synthetic rows built in the test", "--bootstrap-resamples", "100"]) == 0
    printed = capsys.readouterr().out
    assert "| mean_ratio_accuracy (paper's 'accuracy') |" in printed and "unmatched ids: 3" in printed
    r = json.loads((out / "report.json").read_text())
    assert r["n"] == 38 and r["n_unmatched"] == 3 and r["n_pred_errors"] == 1
    assert r["unmatched"] == {"pred_only": ["img038", "img039"], "human_only": ["only_human"]}
    assert r["data"] == f"synthetic rows built in the test | predictions: {p} | human: {h}"
    assert r["human_confidence"]["n_from_factor_gcs"] == 39
    for key in ("gcs", "dpcs"):
        for field in ("mean_pred", "mean_human", "mean_ratio_accuracy", "mae", "rmse", "srcc", "plcc", "krcc",
                      "within_1", "kappa", "histogram"):
            assert field in r[key]
    assert (out / "histograms.png").stat().st_size > 5000 and (out / "report.md").exists()


def _bad_case(tmp_path, bad):
    p = tmp_path / "preds.jsonl"
    p.write_text(bad)
    h = tmp_path / "h.csv"
    h.write_text("id,confidence\na,5\nb,6\n")
    return ["eval", "alignment", "--pred", str(p), "--human", str(h), "--out", str(tmp_path / "o"),
            "--data-description", "x"]


@pytest.mark.parametrize("bad,needle", [
    ('{"id": "a", "gcs": 3, "dpcs": 3}\n{"id": "b", "gcs": 3\n', "preds.jsonl line 2: not valid JSON"),
    ('{"id": "a", "gcs": 3, "dpcs": 3}\n{"id": "b", "gcs": 30, "dpcs": 3}\n', "preds.jsonl line 2: gcs = 30"),
    ('{"id": "z", "gcs": 3, "dpcs": 3}\n', "no id is in both"),
])
def test_cli_bad_input_exit_2_one_line(tmp_path, capsys, bad, needle):
    assert main(_bad_case(tmp_path, bad)) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cleanmap eval: error:") and needle in lines[0]
    assert not (tmp_path / "o").exists()


def test_cli_bad_input_as_a_process(tmp_path):
    argv = _bad_case(tmp_path, '{"id": "a", "gcs": 3, "dpcs": 3}\n{"id": "a", "gcs": 4, "dpcs": 4}\n')
    res = subprocess.run([sys.executable, "-m", "cleanmap_train", *argv], capture_output=True, text=True)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.strip() == (f"cleanmap eval: error: {tmp_path / 'preds.jsonl'} line 2: id 'a' appears twice "
                                  f"(first at {tmp_path / 'preds.jsonl'} line 1)")


def test_cli_bad_weight_and_variant_for_human_gcs(tmp_path, capsys):
    argv = _bad_case(tmp_path, '{"id": "a", "gcs": 3, "dpcs": 3}\n')
    assert main([*argv, "--weight", "fogg=1"]) == 2
    assert "unknown factor key 'fogg'" in capsys.readouterr().err
    h = tmp_path / "h.csv"
    h.write_text("id,visibility,occlusion\na,1,10\n")
    assert main([*argv, "--variant", "clamped", "--no-plots", "--bootstrap-resamples", "10"]) == 0
    r = json.loads((tmp_path / "o" / "report.json").read_text())
    assert r["human"]["mean"] == 0.0 and r["human_confidence"]["variant"] == "clamped"  # paper: |1 - 2| = 1
    assert not (tmp_path / "o" / "histograms.png").exists()
