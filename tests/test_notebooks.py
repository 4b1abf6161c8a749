"""Execute the walkthroughs in notebooks/ (jupytext percent files) with small settings (nbclient).

Each notebook has one cell tagged ``parameters`` (papermill's convention); the test inserts a
cell after it with small values and output paths under tmp, runs the notebook in a fresh kernel
from the repository root and checks numbers in its outputs. The notebooks' own ``assert`` cells
fail the run if a result is wrong.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")
nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


def execute(name: str, params: dict) -> str:
    """Run notebook ``name`` with ``params`` overriding its parameters cell; returns its text output."""
    nb = jupytext.read(NOTEBOOKS / name)
    if params:
        cells = [i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])]
        assert len(cells) == 1, f"{name}: expected one cell tagged 'parameters', found {len(cells)}"
        src = "\n".join(f"{k} = {v!r}" for k, v in params.items())
        nb.cells.insert(cells[0] + 1, nbformat.v4.new_code_cell(src))
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(ROOT)}}).execute()
    texts = []
    for c in nb.cells:
        for o in c.get("outputs", []):
            if o.get("output_type") == "stream":
                texts.append(o["text"])
            elif "data" in o and "text/plain" in o["data"]:
                texts.append(o["data"]["text/plain"])
    return "\n".join(texts)


def test_every_notebook_has_a_test():
    names = sorted(p.name for p in NOTEBOOKS.glob("*.py"))
    assert names == ["01_confidence_math.py", "02_generator_and_degradations.py", "03_train_and_score.py",
                     "04_alignment_report.py", "05_fusion_lanelet2.py"]


def test_confidence_math_notebook():
    text = execute("01_confidence_math.py", {})
    assert "S_L = 1, P = 9.0: paper DPCS 8.0, clamped DPCS 0.0" in text
    m = re.search(r"P\(1\) = ([0-9.]+), P\(10\) = ([0-9.]+)", text)
    assert m and float(m.group(2)) > float(m.group(1))


def test_generator_notebook(tmp_path):
    text = execute("02_generator_and_degradations.py", {"N_IMAGES": 12, "IMAGE_SIZE": 64, "SHEET_SIZE": 48,
                                                         "PER_QUALITY": 2})
    assert "label DPCS" in text  # the histogram table of the 12-image dataset
    m = re.search(r"mean label DPCS by quality: \[([^\]]+)\]", text)
    values = [float(v) for v in m.group(1).split(",")]
    assert len(values) == 5 and values[0] > values[-1]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Notebook 3 on 32 images and 2 steps; its outputs feed notebook 4."""
    out = tmp_path_factory.mktemp("nb") / "03"
    text = execute("03_train_and_score.py", {"N_TRAIN": 32, "N_HELDOUT": 12, "PRETRAIN_STEPS": 2, "MAX_STEPS": 2,
                                             "IMAGE_SIZE": 64,
                                             "EVAL_ROWS": 1, "OUT": str(out)})
    return out, text


@pytest.mark.slow
def test_train_and_score_notebook(trained):
    out, text = trained
    assert "first-stage steps: 2 | tower tokens cached: True" in text
    assert "2 steps in" in text and "12 images; DPCS SRCC vs oracle DPCS" in text
    assert (out / "model" / "scoring_config.json").is_file()
    assert len((out / "heldout_scores.jsonl").read_text().splitlines()) == 12


@pytest.mark.slow
def test_alignment_notebook(trained, tmp_path):
    out, _ = trained
    text = execute("04_alignment_report.py", {"HELDOUT_DIR": str(out / "heldout_data"),
                                              "PRED_FILE": str(out / "heldout_scores.jsonl"),
                                              "OUT": str(tmp_path / "alignment"), "RESAMPLES": 20})
    assert "oracle labels from the synthetic generator" in text
    assert (tmp_path / "alignment" / "report.md").is_file() and (tmp_path / "alignment" / "scatter.png").is_file()


def test_fusion_notebook(tmp_path):
    text = execute("05_fusion_lanelet2.py", {"N_LINK_AREAS": 1, "MAPS_PER_AREA": 2, "IMAGES_PER_MAP": 2,
                                             "OUT": str(tmp_path / "fusion")})
    assert "1 link areas; first:" in text
    assert (tmp_path / "fusion" / "reproduce" / "table.json").is_file()
    assert (tmp_path / "fusion" / "link_area.png").is_file()
