"""Contact sheets: grids of images so a person can check what the data looks like (docs/method.md, "Synthetic data").

:func:`generator_sheet` shows every degradation operator under its condition at a row of
severities, on the same scenes left to right, each cell captioned with the factor label and the
measured visibility. :func:`dataset_sheet` shows the images of an existing dataset grouped by
condition, sorted by visibility.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import datasets
import numpy as np
from PIL import Image

from ..factors import VISIBILITY_KEY
from .conditions import CONDITION_RECIPES, Plan, Step
from .degrade import OPERATORS
from .images import dataset_folder, load_image
from .synth import render_plan

#: (row label, condition, operator, options): one sheet row per operator in its typical condition.
SHEET_ROWS: tuple[tuple[str, str, str, dict], ...] = (
    ("clear_day: shadows", "clear_day", "illumination", {"mode": "shadows"}),
    ("clear_day: blur", "clear_day", "blur_day", {}),
    ("clear_day: occlusion", "clear_day", "occlusion", {}),
    ("clear_day: lane wear", "clear_day", "lane_wear", {}),
    ("glare: over-exposure", "glare", "illumination", {"mode": "over_exposure"}),
    ("dusk: darkness", "dusk", "illumination", {"mode": "darkness"}),
    ("night", "night", "night", {}),
    ("night: blur + noise", "night", "blur_night", {}),
    ("night: street lights", "night", "streetlight_glare", {}),
    ("rain", "rain", "rain", {}),
    ("snow", "snow", "snow", {}),
    ("fog", "fog", "fog", {}),
    ("sandstorm", "sandstorm", "sandstorm", {}),
)
DEFAULT_SEVERITIES: tuple[int, ...] = (0, 2, 4, 6, 8, 10)
_CAPTION_H = 16
_LABEL_W = 170
_BG = (24, 24, 24)
_FG = (235, 235, 235)


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.4) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, _FG, 1, cv2.LINE_AA)


def _cell(image: np.ndarray, caption: str) -> np.ndarray:
    h, w = image.shape[:2]
    out = np.full((h + _CAPTION_H, w, 3), _BG, np.uint8)
    out[:h] = image
    _text(out, caption, (3, h + _CAPTION_H - 4), 0.36)
    return out


def _grid(rows: list[tuple[str, list[np.ndarray]]], header: Sequence[str] | None, cell_w: int, per_cell: int) -> np.ndarray:
    lines = []
    if header is not None:
        head = np.full((22, _LABEL_W + len(header) * per_cell * cell_w, 3), _BG, np.uint8)
        for j, h in enumerate(header):
            _text(head, h, (_LABEL_W + j * per_cell * cell_w + 4, 16), 0.5)
        lines.append(head)
    width = max([_LABEL_W + sum(c.shape[1] for c in cells) for _, cells in rows] + [lines[0].shape[1] if lines else 0])
    for label, cells in rows:
        body = np.concatenate(cells, axis=1) if cells else np.zeros((_CAPTION_H, 0, 3), np.uint8)
        line = np.full((body.shape[0], width, 3), _BG, np.uint8)
        line[:, _LABEL_W:_LABEL_W + body.shape[1]] = body
        _text(line, label, (4, body.shape[0] // 2), 0.45)
        lines.append(line)
    return np.concatenate(lines, axis=0)


def generator_sheet(*, severities: Sequence[int] = DEFAULT_SEVERITIES, per_cell: int = 2, image_size: int = 128,
                    seed: int = 0, rows: Sequence[tuple[str, str, str, dict]] = SHEET_ROWS) -> np.ndarray:
    """(H, W, 3) uint8 RGB grid: one row per operator, columns = severities, ``per_cell`` scenes."""
    out_rows = []
    for r, (label, condition, op, options) in enumerate(rows):
        lighting = CONDITION_RECIPES[condition].lighting
        cells = []
        for s in severities:
            for c in range(per_cell):
                plan = Plan(condition, lighting, (Step(op, int(s), options),))
                frame, labels = render_plan(plan, image_size, seed, r * per_cell + c)
                factor = OPERATORS[op].factor
                cells.append(_cell(frame.image, f"{factor[:5]} {labels[factor]} vis {labels[VISIBILITY_KEY]}"))
        out_rows.append((label, cells))
    header = [f"severity {s}" for s in severities]
    return _grid(out_rows, header, image_size, per_cell)


def dataset_sheet(ds: datasets.Dataset, *, per_condition: int = 8, thumb: int = 128,
                  allow_absolute_paths: bool = False) -> np.ndarray:
    """(H, W, 3) uint8 RGB grid of a dataset: one row per condition, up to ``per_condition``
    images sorted by visibility (null visibility last), captioned with id and visibility. An image
    given only by its path must lie inside the dataset's folder (an absolute path only with
    ``allow_absolute_paths``); else :class:`~.images.ImageDecodeError` naming the row."""
    if len(ds) == 0:
        raise ValueError("the dataset has no rows")
    meta = ds.select_columns([c for c in ("id", "condition", VISIBILITY_KEY) if c in ds.column_names])
    groups: dict[str, list[int]] = {}
    for i, cond in enumerate(meta["condition"] if "condition" in meta.column_names else [None] * len(ds)):
        groups.setdefault(cond or "unknown", []).append(i)
    vis = meta[VISIBILITY_KEY] if VISIBILITY_KEY in meta.column_names else [None] * len(ds)
    raw = ds.cast_column("image", datasets.Image(decode=False))
    rows = []
    for cond in sorted(groups):
        idx = sorted(groups[cond], key=lambda i: (vis[i] is None, vis[i] if vis[i] is not None else 0))
        picks = [idx[round(k * (len(idx) - 1) / max(per_condition - 1, 1))] for k in range(min(per_condition, len(idx)))]
        cells = []
        for i in dict.fromkeys(picks):
            im = load_image(raw[i]["image"], f"row {i} (id {meta['id'][i]!r})", root=dataset_folder(ds),
                            allow_absolute=allow_absolute_paths)
            img = np.array(im.resize((thumb, thumb), Image.BILINEAR))
            v = "-" if vis[i] is None else str(vis[i])
            cells.append(_cell(img, f"vis {v}  {str(meta['id'][i])[-12:]}"))
        rows.append((cond, cells))
    return _grid(rows, None, thumb, 1)


def save_png(image: np.ndarray, path) -> None:
    """Write an RGB array as PNG (raises ``OSError`` naming the path on failure)."""
    ok = cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"{path}: could not write the PNG")
