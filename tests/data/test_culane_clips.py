"""The CULane clip fixtures: clock band cropped, lines kept consistent, split by clip, rows of the schema."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from cleanmap_train.data.culane_clips import (
    CONDITION_LABELS,
    FIXTURE_SCALE,
    annotated_visible_count,
    clock_keep_rows,
    crop_clock_band,
    crop_lines,
    default_root,
    load_culane_split,
    prepare_frame,
    training_rows,
)
from cleanmap_train.data.lane_annotations import parse_lanes
from cleanmap_train.data.lane_importers import read_culane_lines
from cleanmap_train.data.photos import PhotoError
from cleanmap_train.data.schema import validate_dataset

ROOT = default_root()
# the recorder's clock of a 1640x590 CULane frame: white digits in rows 565-589, columns ~437-520
CLOCK_ROWS, CLOCK_COLS = slice(565, 590), slice(437, 521)


def _frame_with_clock() -> np.ndarray:
    img = np.full((590, 1640, 3), 60, np.uint8)
    img[CLOCK_ROWS, CLOCK_COLS] = 255
    return img


def test_crop_removes_the_clock_band():
    out = crop_clock_band(_frame_with_clock())
    assert out.shape == (550, 1640, 3) and clock_keep_rows(590) == 550
    assert out.max() == 60  # no clock pixel left


def test_prepare_frame_crops_scales_and_keeps_lines_consistent(tmp_path):
    Image.fromarray(_frame_with_clock()).save(tmp_path / "00000.jpg", quality=95)
    (tmp_path / "00000.lines.txt").write_text("100 589 200 560 300 540 400 500\n800 589 810 560\n")
    w, h = prepare_frame(tmp_path / "00000.jpg", tmp_path / "00000.lines.txt", tmp_path / "out" / "00000.jpg")
    assert (w, h) == (656, 220)
    img = np.asarray(Image.open(tmp_path / "out" / "00000.jpg").convert("L"))
    assert img.shape == (220, 656) and img.max() < 80  # the white clock is gone (JPEG noise only)
    lanes = read_culane_lines(tmp_path / "out" / "00000.lines.txt")
    # the second lane has no point above the cut: dropped; the first keeps its two points above row 550
    assert lanes == [[(120.0, 216.0), (160.0, 200.0)]]
    assert crop_lines([[(10, 600), (20, 100), (30, 50)]], 550, 0.5) == [[(10.0, 50.0), (15.0, 25.0)]]
    assert crop_lines([[(-5, 100), (20, 100), (30, 50), (40, 40)]], 550, 1.0, width=35) == [[(20.0, 100.0), (30.0, 50.0)]]


def test_fixture_frames_have_no_clock_and_lines_inside():
    split = load_culane_split()
    for f in split.frames:
        img = np.asarray(Image.open(f.image).convert("RGB"))
        assert img.shape == (220, 656, 3), f.id
        for pts in read_culane_lines(f.lines):
            assert all(0 <= x < 656 and 0 <= y < 220 for x, y in pts), f.id
    # every kept row lies above the clock's first row (565 of 590), with a margin
    assert 220 / FIXTURE_SCALE <= CLOCK_ROWS.start - 15


def test_split_keeps_clips_apart():
    split = load_culane_split()
    train_clips, held_clips = {f.clip for f in split.train}, {f.clip for f in split.heldout}
    assert train_clips and held_clips and not train_clips & held_clips
    assert {f.condition for f in split.heldout} == {"clear_day", "night"}
    assert len(split.train) == 25 and len(split.heldout) == 40 and len(split.excluded) == 5
    assert not {f.id for f in split.frames} & set(split.excluded)


def test_split_refuses_a_clip_on_both_sides(tmp_path):
    root = tmp_path / "clips"
    shutil.copytree(ROOT, root)
    data = json.loads((root / "split.json").read_text())
    data["train"].append(data["heldout"].pop(0))  # one frame of a held-out clip moved to train
    (root / "split.json").write_text(json.dumps(data))
    with pytest.raises(PhotoError, match="has frames in both train and heldout"):
        load_culane_split(root)


def test_training_rows_have_the_schema_and_lanes():
    ds = training_rows(image_size=64)
    assert len(ds) == 25 and validate_dataset(ds) == []
    assert set(ds["condition"]) == {"clear_day"} and set(ds["source"]) == {"culane"}
    heldout = {f"culane_clips/{f.id}" for f in load_culane_split().heldout}
    assert not set(ds["id"]) & heldout
    row = ds[0]
    assert row["image"].size == (64, 64)
    for k, v in CONDITION_LABELS["clear_day"].items():
        assert row[k] == v
    assert all(row[k] is None for k in ("blur_day", "illumination", "occlusion", "degradation", "visibility"))
    anns = [parse_lanes(t) for t in ds["lanes"]]
    assert all(not a.complete and len(a.lines) <= 4 for a in anns)  # CULane marks at most four
    assert sum(len(a.lines) == 0 for a in anns) == 1  # one frame (a junction) has an empty .lines.txt in CULane too
    assert sum(annotated_visible_count(t) for t in ds["lanes"]) > 25  # most frames show 2-3 lines
