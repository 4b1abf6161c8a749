"""Helpers of the scoring tests that compare whole outputs (imported by the test modules)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image


def rows_written(out: Path) -> int:
    """Whole lines written to ``out`` so far (0 before it exists): how far a running scorer is."""
    return out.read_bytes().count(b"\n") if out.is_file() else 0


def rows_by_id(rows: list[dict]) -> dict[str, dict]:
    """Rows keyed by id; fails if an id is written twice."""
    out = {r["id"]: r for r in rows}
    assert len(out) == len(rows), "an id is written twice"
    return out


def assert_same_values(a: dict[str, dict], b: dict[str, dict]) -> None:
    """The same ids, the same error rows, every C_L and answer probability within 1e-6."""
    assert a.keys() == b.keys()
    for k in a:
        if "error" in a[k]:
            assert a[k] == b[k]
            continue
        assert b[k]["c_l"] == pytest.approx(a[k]["c_l"], abs=1e-6)
        for f, d in a[k]["distributions"].items():
            assert b[k]["distributions"][f] == pytest.approx(d, abs=1e-6), (k, f)


def scoring_job(d: Path, model, n_images: int, config) -> tuple[Path, Path, dict[str, dict]]:
    """``model`` saved to ``d/model``, ``n_images`` random JPEGs and one unreadable file in ``d/imgs``,
    and one process's rows of them by id (the reference every engine must equal)."""
    from cleanmap_train.scoring import load_scorer, score_dataset
    from cleanmap_train.scoring.writer import read_rows

    model.save_pretrained(d / "model")
    images = d / "imgs"
    images.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n_images):
        Image.fromarray(rng.integers(0, 255, size=(240, 320, 3), dtype=np.uint8)).save(images / f"im{i:04d}.jpg")
    (images / "bad.jpg").write_bytes(b"\xff\xd8 this is not a jpeg")
    reference = d / "one.jsonl"
    summary = score_dataset(load_scorer(d / "model", config, device="cpu"), images, reference, progress=False)
    assert (summary.scored, summary.errors) == (n_images, 1)
    return d / "model", images, rows_by_id(read_rows(reference))
