"""Importers for the public lane datasets' label formats: TuSimple, CULane, and lane instance
masks (docs/method.md, "Lane pretraining"). Each photo becomes one dataset row (the schema of
:mod:`.schema`) whose ``lanes`` column holds its lane annotation (:mod:`.lane_annotations`), so
that the lane questions can be asked of it; the factor columns stay null (not annotated).

Formats read:

* **TuSimple** ``label_data_*.json``: one JSON object per line, ``{"lanes": [[x, ...], ...],
  "h_samples": [y, ...], "raw_file": "clips/.../20.jpg"}``; ``x = -2`` where a lane has no point
  on that row. Paths are relative to the dataset root.
* **CULane** ``*.lines.txt`` next to each image (``foo.jpg`` -> ``foo.lines.txt``): one lane per
  line, ``x y x y ...`` in pixels; an image list (``list/test.txt``, ``list/train_gt.txt``: the
  path is the first field, written with a leading ``/`` relative to the root); and the test
  category lists (``list/test_split/test0_normal.txt`` ... ``test8_night.txt``), whose category
  becomes the row's ``condition`` (:data:`CULANE_CATEGORIES`: ``normal``, ``crowd``, ``hlight``
  (dazzle light), ``shadow``, ``noline``, ``arrow``, ``curve``, ``cross`` (crossroad), ``night``).
* **Instance masks** (e.g. TuSimple's as LaneNet renders them: one grey value per lane): every
  distinct non-zero value is one line.

Lines given as points are drawn as bands :data:`BAND_FRACTION` of the image width wide; their
paint and visibility are then measured as for every source (:func:`~.lane_annotations.
annotation_from_line_masks`). Neither format annotates line type or colour (null), nor every
line of the road (``complete`` is false: CULane draws at most four lanes, TuSimple up to five).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np

from ..jsonl import JsonError, parse_json, read_text_lines
from ..paths import PathOutsideRoot, inside
from .images import ImageDecodeError, load_image
from .lane_annotations import annotation_from_line_masks, dump_lanes
from .schema import empty_row

TUSIMPLE_SOURCE, CULANE_SOURCE, MASKS_SOURCE = "tusimple", "culane", "lane_masks"
#: CULane's nine test categories, in the order of its list/test_split files (test0 ... test8).
CULANE_CATEGORIES: tuple[str, ...] = ("normal", "crowd", "hlight", "shadow", "noline", "arrow", "curve",
                                      "cross", "night")
_CATEGORY_FILE = re.compile(r"^test(\d)_([a-z]+)\.txt$")
#: Width of the band drawn along an annotated lane, as a fraction of the image width.
BAND_FRACTION = 0.012
#: TuSimple's "no point on this row" value.
TUSIMPLE_NO_POINT = -2


class LaneLabelError(ValueError):
    """A lane label file that cannot be read; the message names the file and line."""


def line_bands(shape: tuple[int, int], lines: Sequence[Sequence[tuple[float, float]]]) -> list[np.ndarray]:
    """One (H, W) bool band per lane, drawn through its (x, y) pixel points (anti-aliasing off),
    :data:`BAND_FRACTION` of the width wide (at least 3 px)."""
    h, w = shape
    width = max(3, int(round(BAND_FRACTION * w)))
    out = []
    for pts in lines:
        m = np.zeros((h, w), np.uint8)
        if len(pts) >= 2:
            cv2.polylines(m, [np.round(np.asarray(pts, np.float64)).astype(np.int32)], False, 1, width, cv2.LINE_8)
        out.append(m > 0)
    return out


def _points_inside(pts: Iterable[tuple[float, float]], w: int, h: int) -> list[tuple[float, float]]:
    return [(x, y) for x, y in pts if 0 <= x <= w - 1 and 0 <= y <= h - 1]


def lane_row(image_path: Path, row_id: str, lines: Sequence[Sequence[tuple[float, float]]],
             source: str, condition: str | None = None) -> dict:
    """A dataset row for one photo and its lanes (pixel points); the image's file bytes are kept
    as they are. Points outside the image are dropped; lanes with fewer than two are skipped."""
    try:
        image = np.array(load_image(image_path, str(image_path), mode="RGB"))
    except FileNotFoundError:
        raise ImageDecodeError(f"{image_path}: no such image") from None
    h, w = image.shape[:2]
    kept = [p for p in (_points_inside(pts, w, h) for pts in lines) if len(p) >= 2]
    norm = [tuple((x / max(w - 1, 1), y / max(h - 1, 1)) for x, y in p) for p in kept]
    ann = annotation_from_line_masks(image, line_bands((h, w), kept), points=norm)
    row = empty_row()
    row.update(id=row_id, image={"bytes": image_path.read_bytes(), "path": None}, lanes=dump_lanes(ann),
               source=source, condition=condition)
    return row


# --------------------------------------------------------------------------- TuSimple
def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def read_tusimple_labels(path: str | Path) -> list[tuple[str, list[list[tuple[float, float]]]]]:
    """``(raw_file, lanes as (x, y) pixel points)`` per line of a TuSimple label file; a bad line
    is a :class:`LaneLabelError` naming ``path:line``."""
    return [(raw, lanes) for _, (raw, lanes) in _numbered_labels(path)]


def _numbered_labels(path: str | Path) -> list[tuple[int, tuple[str, list[list[tuple[float, float]]]]]]:
    """``(line number, (raw_file, lanes))`` per label line of ``path`` (blank lines skipped)."""
    p = Path(path)
    out = []
    for n, text in enumerate(read_text_lines(p), 1):
        if not text.strip():
            continue
        where = f"{p}:{n}"
        try:
            obj = parse_json(text)
        except JsonError as e:
            raise LaneLabelError(f"{where}: not a JSON object: {e.problem}") from None
        if not isinstance(obj, dict) or not {"lanes", "h_samples", "raw_file"} <= set(obj):
            raise LaneLabelError(f"{where}: expected an object with lanes, h_samples and raw_file")
        ys, lanes, raw = obj["h_samples"], obj["lanes"], obj["raw_file"]
        if not isinstance(raw, str) or not raw:
            raise LaneLabelError(f"{where}: raw_file must be a non-empty path")
        numbers = isinstance(ys, list) and all(_number(y) for y in ys)
        if not numbers or not isinstance(lanes, list):
            raise LaneLabelError(f"{where}: h_samples must be a list of numbers and lanes a list of lists")
        if (bad := next((y for y in ys if not math.isfinite(y)), None)) is not None:
            raise LaneLabelError(f"{where}: h_samples holds {bad!r}; every y must be a finite number")
        pts_all = []
        for k, xs in enumerate(lanes):
            if not isinstance(xs, list) or len(xs) != len(ys) or not all(_number(x) for x in xs):
                raise LaneLabelError(f"{where}: lane {k} must hold one x per h_sample ({len(ys)}), "
                                     f"{TUSIMPLE_NO_POINT} where it has no point")
            # NaN or Infinity (which Python's JSON parser reads) would fall outside the image and
            # the lane would vanish without a word
            if (i := next((i for i, x in enumerate(xs) if not math.isfinite(x)), None)) is not None:
                raise LaneLabelError(f"{where}: lane {k} has x={xs[i]!r} at h_sample {ys[i]}; an x must be a "
                                     f"finite number ({TUSIMPLE_NO_POINT} where the lane has no point)")
            pts_all.append([(float(x), float(y)) for x, y in zip(xs, ys, strict=True) if x != TUSIMPLE_NO_POINT])
        out.append((n, (raw, pts_all)))
    return out


def import_tusimple(label_files: Sequence[str | Path], root: str | Path, *, max_rows: int | None = None) -> list[dict]:
    """Rows of the photos of TuSimple ``label_files`` (paths relative to ``root``); ids are the
    ``raw_file`` paths, so a ``raw_file`` given twice (in one file or two) is an error. Errors
    name the label file and line."""
    rows = []
    first: dict[str, str] = {}
    for lf in label_files:
        for n, (raw, lanes) in _numbered_labels(lf):
            if raw in first:
                raise LaneLabelError(f"{lf}:{n}: raw_file {raw!r} is already labelled at {first[raw]}; "
                                     "a photo is one row (its id)")
            first[raw] = f"{lf}:{n}"
            try:
                image = inside(root, raw, what="raw_file")
            except PathOutsideRoot as e:
                raise LaneLabelError(f"{lf}:{n}: {e}") from None
            try:
                rows.append(lane_row(image, raw, lanes, TUSIMPLE_SOURCE))
            except ImageDecodeError as e:
                raise LaneLabelError(f"{lf}:{n}: {e}") from None
            if max_rows is not None and len(rows) >= max_rows:
                return rows
    return rows


# --------------------------------------------------------------------------- CULane
def read_culane_lines(path: str | Path) -> list[list[tuple[float, float]]]:
    """The lanes of a CULane ``.lines.txt`` (one lane per line, ``x y x y ...`` in pixels); a bad
    line is a :class:`LaneLabelError` naming ``path:line``. A missing file is no lane."""
    p = Path(path)
    if not p.exists():
        return []
    try:
        lines = read_text_lines(p)
    except OSError as e:  # a FIFO, a device, a folder: refused, never waited on
        raise LaneLabelError(str(e) if str(p) in str(e) else f"{p}: cannot read ({e})") from None
    lanes = []
    for n, text in enumerate(lines, 1):
        parts = text.split()
        if not parts:
            continue
        try:
            values = [float(v) for v in parts]
        except ValueError:
            raise LaneLabelError(f"{p}:{n}: expected numbers 'x y x y ...', got {text[:60]!r}") from None
        if len(values) % 2 or not all(np.isfinite(values)):
            raise LaneLabelError(f"{p}:{n}: expected finite (x, y) pairs, got {len(values)} numbers")
        lanes.append(list(zip(values[0::2], values[1::2], strict=True)))
    return lanes


def culane_entry(text: str) -> str:
    """A CULane list line -> the image path relative to the root (its first field, the leading
    ``/`` of the format removed)."""
    return text.split()[0].lstrip("/")


def read_culane_list(path: str | Path) -> list[str]:
    """The image paths of a CULane list file (``list/test.txt``, ``train_gt.txt``, a category list)."""
    return [culane_entry(t) for t in read_text_lines(path) if t.strip()]


def read_culane_categories(split_dir: str | Path) -> dict[str, str]:
    """Image path -> CULane test category, from the ``test<k>_<name>.txt`` files of ``split_dir``
    (``list/test_split``). An image in two lists, an unknown category name or a folder with
    none of the files is a :class:`LaneLabelError`."""
    d = Path(split_dir)
    files = sorted(f for f in d.iterdir() if _CATEGORY_FILE.match(f.name)) if d.is_dir() else []
    if not files:
        raise LaneLabelError(f"{d}: no CULane category lists (test0_normal.txt ... test8_night.txt)")
    out: dict[str, str] = {}
    for f in files:
        name = _CATEGORY_FILE.match(f.name).group(2)
        if name not in CULANE_CATEGORIES:
            raise LaneLabelError(f"{f}: unknown CULane category {name!r} (known: {', '.join(CULANE_CATEGORIES)})")
        for n, text in enumerate(read_text_lines(f), 1):
            if not text.strip():
                continue
            key = culane_entry(text)
            if key in out and out[key] != name:
                raise LaneLabelError(f"{f}:{n}: {key} is already in the {out[key]!r} list")
            out[key] = name
    return out


def import_culane(root: str | Path, images: Sequence[str], *, categories: dict[str, str] | None = None,
                  where: str = "image list") -> list[dict]:
    """Rows of the CULane photos ``images`` (paths relative to ``root``, each with its
    ``.lines.txt`` beside it; none = no lane), ``condition`` from ``categories`` where given.
    The paths are the ids: one listed twice is a :class:`LaneLabelError`."""
    first: dict[str, int] = {}
    for n, rel in enumerate(images, 1):  # before any image is read: the path is the row's id
        if rel in first:
            raise LaneLabelError(f"{where} entry {n}: {rel} is already entry {first[rel]}; a photo is one row")
        first[rel] = n
    rows = []
    for n, rel in enumerate(images, 1):
        entry = Path(rel)
        try:  # the label file too: a .lines.txt linked out of the root is not read
            image = inside(root, entry, what="image")
            label = inside(root, entry.parent / f"{entry.stem}.lines.txt", what="label file")
        except PathOutsideRoot as e:
            raise LaneLabelError(f"{where} entry {n}: {e}") from None
        lanes = read_culane_lines(label)
        try:
            rows.append(lane_row(image, rel, lanes, CULANE_SOURCE, (categories or {}).get(rel)))
        except ImageDecodeError as e:
            raise LaneLabelError(f"{where} entry {n}: {e}") from None
    return rows


# --------------------------------------------------------------------------- instance masks
def lines_from_instance_mask(mask: np.ndarray) -> list[np.ndarray]:
    """One (H, W) bool mask per distinct non-zero value of an instance mask (in value order)."""
    m = np.asarray(mask)
    if m.ndim == 3:
        m = m[..., 0]
    return [m == v for v in np.unique(m) if v != 0]


def instance_mask_row(image_path: Path, mask_path: Path, row_id: str, source: str = MASKS_SOURCE,
                      condition: str | None = None) -> dict:
    """A dataset row for a photo and its lane instance mask (same size; errors name the files)."""
    image = np.array(load_image(image_path, str(image_path), mode="RGB"))
    mask = np.array(load_image(mask_path, str(mask_path), mode="L"))
    if mask.shape != image.shape[:2]:
        raise LaneLabelError(f"{mask_path}: mask size {mask.shape[::-1]} differs from {image_path.name} "
                             f"{image.shape[1::-1]}")
    ann = annotation_from_line_masks(image, lines_from_instance_mask(mask))
    row = empty_row()
    row.update(id=row_id, image={"bytes": image_path.read_bytes(), "path": None}, lanes=dump_lanes(ann),
               source=source, condition=condition)
    return row
