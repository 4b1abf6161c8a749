"""Lane annotations: which lines an image shows, their type, colour, side and visibility
(docs/method.md, "Lane pretraining"). They are the answers of the lane questions
(:mod:`.lane_questions`), stored in the dataset's nullable ``lanes`` column as JSON.

The JSON of one image (``LANES_VERSION`` 1)::

    {"v": 1, "complete": true, "ego_lane": 2,
     "lines": [{"side": -1, "style": "dashed", "colour": "white", "visible": true,
                "points": [[0.42, 0.99], [0.47, 0.71], ...]}, ...]}

* ``lines``, left to right: ``side`` is the line's place relative to the ego lane (the camera's):
  -1 the ego lane's left line, +1 its right line, -2 the next line to the left, +2 the next to the
  right ...; ``style`` one of :data:`LINE_STYLES`, ``colour`` one of :data:`LINE_COLOURS`,
  ``visible`` a bool, each null where not annotated; ``points`` (optional) (x, y) along the line in
  fractions of the image width and height (so they survive resizing), far or near end first.
* ``complete``: true when every painted line in view is listed (the synthetic generator);
  false for datasets that annotate only some lines (CULane: at most four; TuSimple: up to five).
* ``ego_lane``: the camera's lane counted from the left, 1-based, where all the road's lanes are
  in view; else null.

``visible`` is measured the same way for every source: the tile qualities q_t of the visibility
label (:func:`~.visibility.tile_quality`, over all the lines' paint before any degradation, in
the final image), averaged over the tiles of one line, give that line's own S_L; the line is
visible when it is at least :data:`LINE_VISIBLE_MIN`. Synthetic lines come from
the scene's geometry (:func:`~.scenes.line_markings`); real lines from instance masks or point
lists (:func:`annotation_from_line_masks`), their paint found by :func:`~.paint.paint_mask`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..jsonl import JsonError, parse_json, quoted
from .paint import MIN_PAINT_PIXELS, paint_mask
from .scenes import MARKING_SHIFT, LineMarking, SceneParams, line_centre_points, line_markings
from .visibility import MIN_LANE_PIXELS, measure_visibility, tile_quality, tile_size, tile_sums

LANES_COLUMN = "lanes"
LANES_VERSION = 1
LINE_STYLES: tuple[str, ...] = ("solid", "dashed", "double")
LINE_COLOURS: tuple[str, ...] = ("white", "yellow")
#: A line whose own S_L (0..10, :func:`~.visibility.measure_visibility` on its pixels) is at least this is visible.
LINE_VISIBLE_MIN = 3
#: A line is in view when its pixels span at least this fraction of the image rows.
MIN_LINE_ROWS_FRACTION = 0.05
#: The largest ego-lane number and line count the schema accepts.
MAX_LANES, MAX_LINES = 8, 9


@dataclass(frozen=True)
class LaneLine:
    """One annotated line (see the module docstring); None = not annotated."""

    side: int
    style: str | None = None
    colour: str | None = None
    visible: bool | None = None
    points: tuple[tuple[float, float], ...] | None = None

    def x_at(self, y: float) -> float | None:
        """The line's x (fraction of the width) at row ``y`` (fraction of the height), linearly
        interpolated between its points; None without points or where its points do not span ``y``."""
        if not self.points or len(self.points) < 2:
            return None
        pts = np.asarray(sorted(self.points, key=lambda p: p[1]), np.float64)
        if not pts[0, 1] <= y <= pts[-1, 1]:
            return None
        return float(np.interp(y, pts[:, 1], pts[:, 0]))


@dataclass(frozen=True)
class LaneAnnotation:
    """The lane annotation of one image: its lines left to right, whether the list is complete,
    and the ego lane (1-based from the left) or None."""

    lines: tuple[LaneLine, ...]
    complete: bool = False
    ego_lane: int | None = None

    def line(self, side: int) -> LaneLine | None:
        """The line at ``side`` (-1 left of the ego lane, +1 right), or None if not listed."""
        return next((ln for ln in self.lines if ln.side == side), None)


def dump_lanes(ann: LaneAnnotation) -> str:
    """The compact JSON of ``ann`` (the ``lanes`` column's value)."""
    lines = []
    for ln in ann.lines:
        d = {"side": ln.side, "style": ln.style, "colour": ln.colour, "visible": ln.visible}
        if ln.points is not None:
            d["points"] = [[round(float(x), 4), round(float(y), 4)] for x, y in ln.points]
        lines.append(d)
    return json.dumps({"v": LANES_VERSION, "complete": bool(ann.complete), "ego_lane": ann.ego_lane,
                       "lines": lines}, separators=(",", ":"))


def _choice(d: dict, key: str, allowed: tuple[str, ...], where: str) -> str | None:
    v = d.get(key)
    if v is not None and v not in allowed:
        raise ValueError(f"{where}: {key}={v!r} is not one of {allowed} or null")
    return v


def parse_lanes(text: str, where: str = "lanes") -> LaneAnnotation:
    """The ``lanes`` JSON -> :class:`LaneAnnotation`; ``ValueError`` naming ``where`` and the problem."""
    if not isinstance(text, str):
        raise ValueError(f"{where}: not valid JSON: expected a JSON text, got {type(text).__name__}")
    try:
        d = parse_json(text)
    except JsonError as e:
        raise ValueError(f"{where}: not valid JSON: {e.detail} (line {e.line})") from None
    if not isinstance(d, dict) or d.get("v") != LANES_VERSION:
        raise ValueError(f"{where}: expected an object with \"v\": {LANES_VERSION}")
    unknown = sorted(set(d) - {"v", "complete", "ego_lane", "lines"})
    if unknown:
        raise ValueError(f"{where}: {len(unknown)} unknown key(s) {quoted(', '.join(unknown))}")
    complete = d.get("complete", False)
    if not isinstance(complete, bool):
        raise ValueError(f"{where}: complete={complete!r} must be true or false")
    ego = d.get("ego_lane")
    if ego is not None and (isinstance(ego, bool) or not isinstance(ego, int) or not 1 <= ego <= MAX_LANES):
        raise ValueError(f"{where}: ego_lane={ego!r} must be an integer in 1..{MAX_LANES} or null")
    raw_lines = d.get("lines", [])
    if not isinstance(raw_lines, list) or len(raw_lines) > MAX_LINES:
        raise ValueError(f"{where}: lines must be a list of at most {MAX_LINES} objects")
    lines, sides = [], []
    for k, ln in enumerate(raw_lines):
        w = f"{where} line {k}"
        if not isinstance(ln, dict):
            raise ValueError(f"{w}: must be an object")
        extra = sorted(set(ln) - {"side", "style", "colour", "visible", "points"})
        if extra:
            raise ValueError(f"{w}: {len(extra)} unknown key(s) {quoted(', '.join(extra))}")
        side = ln.get("side")
        if isinstance(side, bool) or not isinstance(side, int) or side == 0 or abs(side) > MAX_LINES:
            raise ValueError(f"{w}: side={side!r} must be a non-zero integer (-1 left of the ego lane, +1 right)")
        vis = ln.get("visible")
        if vis is not None and not isinstance(vis, bool):
            raise ValueError(f"{w}: visible={vis!r} must be true, false or null")
        pts = ln.get("points")
        if pts is not None:
            ok = isinstance(pts, list) and all(
                isinstance(p, list) and len(p) == 2
                and all(isinstance(c, (int, float)) and not isinstance(c, bool) and 0.0 <= c <= 1.0 for c in p)
                for p in pts)
            if not ok:
                raise ValueError(f"{w}: points must be a list of [x, y] pairs in 0..1 (fractions of the image)")
            pts = tuple((float(x), float(y)) for x, y in pts)
        lines.append(LaneLine(side, _choice(ln, "style", LINE_STYLES, w), _choice(ln, "colour", LINE_COLOURS, w),
                              vis, pts))
        sides.append(side)
    if sides != sorted(sides) or len(set(sides)) != len(sides):
        raise ValueError(f"{where}: lines must be listed left to right with distinct sides, got sides {sides}")
    return LaneAnnotation(tuple(lines), complete, ego)


def line_scores(image: np.ndarray, line_masks: Sequence[np.ndarray]) -> list[int | None]:
    """Each line's own S_L (0..10) in ``image`` ((H, W, 3) uint8 RGB): the tile qualities of all
    the lines' pixels together (:func:`~.visibility.tile_quality`, one pass), averaged over the
    tiles holding at least ``MIN_LANE_PIXELS`` of that line's pixels (or any, for a short line);
    None for a line with no pixels or no road beside them."""
    masks = [np.asarray(m, bool) for m in line_masks]
    union = np.zeros(np.asarray(image).shape[:2], bool)
    for m in masks:
        union |= m
    if not union.any():
        return [None] * len(masks)
    q, _, n = tile_quality(image, union)
    t = tile_size(union.shape)
    out: list[int | None] = []
    for m in masks:
        own = tile_sums(m.astype(np.float32), t)
        use = (own >= MIN_LANE_PIXELS) & (n > 0)
        if not use.any():
            use = (own > 0) & (n > 0)
        out.append(int(np.clip(np.floor(10 * q[use].mean() + 0.5), 0, 10)) if use.any() else None)
    return out


def line_visible(image: np.ndarray, line_mask: np.ndarray) -> bool:
    """True when one line's pixels ``line_mask`` ((H, W) bool) are visible in ``image``: its S_L
    (:func:`~.visibility.measure_visibility` on that line alone) is at least
    :data:`LINE_VISIBLE_MIN`; False for an empty mask."""
    if not np.asarray(line_mask).any():
        return False
    return measure_visibility(image, line_mask).score >= LINE_VISIBLE_MIN


def _visible(score: int | None) -> bool:
    return score is not None and score >= LINE_VISIBLE_MIN


def in_view(line_mask: np.ndarray) -> bool:
    """True when the line's pixels span at least :data:`MIN_LINE_ROWS_FRACTION` of the rows."""
    rows = np.asarray(line_mask).any(axis=1)
    return rows.sum() >= max(1.0, MIN_LINE_ROWS_FRACTION * rows.size)


def scene_lanes(params: SceneParams, lane_mask: np.ndarray, image: np.ndarray,
                markings: Sequence[LineMarking] | None = None) -> LaneAnnotation:
    """The complete annotation of a rendered scene: every line in view (its pixels: the scene's
    line polygons within ``lane_mask``, the paint before degradation), its style and colour from
    ``params``, visible as measured in the final ``image``, centre points from the geometry.
    ``markings`` (default: recomputed from ``params``) are the scene's lines as rendered."""
    h, w = lane_mask.shape
    mask = np.asarray(lane_mask, bool)
    kept, edges_in_view = [], 0
    for marking in line_markings(params, (h, w)) if markings is None else markings:
        cov = np.zeros((h, w), np.uint8)
        cv2.fillPoly(cov, list(marking.polygons), 255, cv2.LINE_AA, MARKING_SHIFT)
        own = (cov >= 128) & mask
        if in_view(own):
            kept.append((marking, own))
            edges_in_view += marking.index in (0, params.n_lanes)
    scores = line_scores(image, [own for _, own in kept])
    lines = []
    for (marking, _), score in zip(kept, scores, strict=True):
        pts = line_centre_points(params, (h, w), marking) / np.array([w - 1, h - 1], np.float64)
        lines.append(LaneLine(marking.side, marking.style, marking.colour, _visible(score),
                              tuple(map(tuple, np.clip(pts, 0.0, 1.0))) if len(pts) >= 2 else None))
    ego = params.ego_lane + 1 if edges_in_view == 2 else None
    return LaneAnnotation(tuple(lines), complete=True, ego_lane=ego)


def synthetic_lanes(frame, image: np.ndarray | None = None) -> str:
    """The ``lanes`` JSON of a synthetic frame (``frame.info["scene"]`` and ``["lines"]``, ``frame.lane_mask``), its
    visibility measured in ``image`` (default ``frame.image``, the final pixels)."""
    return dump_lanes(scene_lanes(frame.info["scene"], frame.lane_mask, frame.image if image is None else image,
                                  frame.info.get("lines")))


def _bottom_x_of_mask(mask: np.ndarray) -> float:
    """x (pixels) where a line mask's lowest quarter, fitted as a straight line, meets the bottom row."""
    ys, xs = np.nonzero(mask)
    lo = ys >= ys.max() - 0.25 * max(int(np.ptp(ys)), 1)
    if np.ptp(ys[lo]) < 1:
        return float(xs[lo].mean())
    slope, icpt = np.polyfit(ys[lo].astype(np.float64), xs[lo].astype(np.float64), 1)
    return float(slope * (mask.shape[0] - 1) + icpt)


def mask_points(mask: np.ndarray, n: int = 12) -> tuple[tuple[float, float], ...] | None:
    """Up to ``n`` (x, y) points (fractions of the image) along a line mask: the mean column of
    its pixels on ``n`` evenly spaced rows of its extent."""
    h, w = mask.shape
    rows = np.nonzero(mask.any(axis=1))[0]
    if rows.size < 2:
        return None
    out = []
    for r in np.unique(np.linspace(rows.min(), rows.max(), n).round().astype(int)):
        cols = np.nonzero(mask[r])[0]
        if cols.size:
            out.append((float(cols.mean()) / max(w - 1, 1), float(r) / max(h - 1, 1)))
    return tuple(out) if len(out) >= 2 else None


def annotation_from_line_masks(image: np.ndarray, line_masks: Sequence[np.ndarray],
                               points: Sequence[Sequence[tuple[float, float]] | None] | None = None,
                               ) -> LaneAnnotation:
    """The annotation of a real photo from one (H, W) bool band mask per annotated line.

    Sides: each line's near end is extrapolated to the bottom row; lines meeting it left of the
    image centre (the camera) are -1, -2 ... outwards, the others +1, +2 ... . Visible: the paint
    inside the band (:func:`~.paint.paint_mask`) measured by :func:`line_visible` (no paint
    found: not visible). ``points`` (fractions, per line) default to :func:`mask_points`. Style,
    colour and the ego lane are not annotated (null); ``complete`` is False.
    """
    img = np.asarray(image)
    kept = [(k, np.asarray(m, bool)) for k, m in enumerate(line_masks) if np.asarray(m).any()]
    for k, m in kept:
        if m.shape != img.shape[:2]:
            raise ValueError(f"line {k}: mask shape {m.shape} does not match the image {img.shape[:2]}")
    centre = (img.shape[1] - 1) / 2.0
    placed = sorted(((_bottom_x_of_mask(m), k, m) for k, m in kept), key=lambda t: t[0])
    left = [t for t in placed if t[0] < centre]
    right = [t for t in placed if t[0] >= centre]
    lines = []
    for i, (_, k, m) in enumerate(left):
        lines.append((-(len(left) - i), k, m))
    for i, (_, k, m) in enumerate(right):
        lines.append((i + 1, k, m))
    paints = [paint_mask(img, m) for _, _, m in lines]
    paints = [p if p.sum() >= MIN_PAINT_PIXELS else np.zeros_like(p) for p in paints]
    scores = line_scores(img, paints)
    out = []
    for (side, k, m), score in zip(lines, scores, strict=True):
        visible = _visible(score)
        pts = points[k] if points is not None and points[k] is not None else mask_points(m)
        out.append(LaneLine(side, None, None, visible, tuple(pts) if pts else None))
    return LaneAnnotation(tuple(out), complete=False, ego_lane=None)
