"""Tiling a map into link areas of a given length and picking multi-lane ones (SPEC section 8).

The paper's link areas are road segments of a survey map; ours are squares of side ``length``
metres on a grid over the map, each holding the lane lines clipped to it. :func:`pick_link_areas`
keeps the tiles that look like a road segment with several lanes: enough lane lines that run
through most of the tile, mostly parallel (length-weighted share of line direction within
``max_angle_deg`` of the tile's dominant direction), and no two lines closer than
``min_line_gap`` anywhere. Lines that touch or nearly touch (lane merges and forks, a curb right
beside a marking) form one DBSCAN cluster, which the fusion cannot split into lane lines; the
paper's link areas are road segments with separate lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import SegmentIndex, clip_polyline_to_box, polyline_length
from .maps import LaneLine, MapError


@dataclass
class Tile:
    """One grid square: ``id``, ``bounds = (xmin, ymin, xmax, ymax)`` and the lanes clipped to it."""

    id: str
    bounds: tuple[float, float, float, float]
    lanes: list[LaneLine]

    @property
    def lane_length(self) -> float:
        return float(sum(lane.length for lane in self.lanes))


def tile_lanes(lanes: list[LaneLine], length: float, *, origin: tuple[float, float] | None = None,
               min_piece_length: float = 2.0) -> list[Tile]:
    """Cut lane lines into square tiles of side ``length`` m; tiles without lanes are left out.

    Pieces shorter than ``min_piece_length`` after clipping are dropped. A lane that leaves and
    re-enters a tile gives pieces ``<id>#0``, ``<id>#1``... Tile ids are ``t<col>_<row>``.
    """
    if length <= 0:
        raise ValueError(f"tile length must be positive, got {length}")
    if not lanes:
        raise MapError("tile_lanes: the map has no lane lines")
    allp = np.concatenate([lane.points for lane in lanes])
    x0, y0 = (allp.min(axis=0) if origin is None else np.asarray(origin, dtype=np.float64))
    ij_min = np.floor((allp.min(axis=0) - [x0, y0]) / length).astype(int)
    ij_max = np.floor((allp.max(axis=0) - [x0, y0]) / length).astype(int)
    tiles: dict[tuple[int, int], list[LaneLine]] = {}
    for lane in lanes:
        lo = np.floor((lane.points.min(axis=0) - [x0, y0]) / length).astype(int)
        hi = np.floor((lane.points.max(axis=0) - [x0, y0]) / length).astype(int)
        for i in range(max(lo[0], ij_min[0]), min(hi[0], ij_max[0]) + 1):
            for j in range(max(lo[1], ij_min[1]), min(hi[1], ij_max[1]) + 1):
                box = (x0 + i * length, y0 + j * length, x0 + (i + 1) * length, y0 + (j + 1) * length)
                pieces = [p for p in clip_polyline_to_box(lane.points, box) if polyline_length(p) >= min_piece_length]
                for k, p in enumerate(pieces):
                    pid = lane.id if len(pieces) == 1 else f"{lane.id}#{k}"
                    tiles.setdefault((i, j), []).append(LaneLine(pid, p, lane.type, lane.subtype))
    out = []
    for (i, j), tl in sorted(tiles.items()):
        box = (float(x0 + i * length), float(y0 + j * length), float(x0 + (i + 1) * length), float(y0 + (j + 1) * length))
        out.append(Tile(f"t{i}_{j}", box, tl))
    return out


def direction_stats(lanes: list[LaneLine], max_angle_deg: float = 20.0) -> tuple[np.ndarray, float]:
    """Dominant lane direction ``(2,)`` (axial, length-weighted) and the share of lane length
    whose direction lies within ``max_angle_deg`` of it."""
    segs = np.concatenate([np.diff(lane.points, axis=0) for lane in lanes])
    w = np.linalg.norm(segs, axis=1)
    ang = np.arctan2(segs[:, 1], segs[:, 0])
    # axial mean by angle doubling: a line and its reverse count as the same direction
    c, s = (w * np.cos(2 * ang)).sum(), (w * np.sin(2 * ang)).sum()
    mean = 0.5 * np.arctan2(s, c)
    diff = np.abs(np.angle(np.exp(1j * 2 * (ang - mean)))) / 2
    share = float(w[diff <= np.radians(max_angle_deg)].sum() / max(w.sum(), 1e-12))
    return np.array([np.cos(mean), np.sin(mean)]), share


def min_line_gap(lanes: list[LaneLine], spacing: float = 0.5) -> float:
    """Smallest distance (m) between any two of the lanes (``inf`` for fewer than two)."""
    best = float("inf")
    for i, lane in enumerate(lanes):
        others = [other.points for j, other in enumerate(lanes) if j != i]
        if others:
            best = min(best, float(SegmentIndex(others).query(lane.sample(spacing)).distance.min()))
    return best


def pick_link_areas(tiles: list[Tile], n: int, *, min_lines: int = 4, min_line_fraction: float = 0.5,
                    min_parallel_share: float = 0.8, max_angle_deg: float = 20.0,
                    min_gap: float = 2.0) -> list[Tile]:
    """The ``n`` tiles that best look like a multi-lane road segment.

    A tile qualifies when at least ``min_lines`` of its lanes are longer than
    ``min_line_fraction`` of the tile side, ``min_parallel_share`` of its lane length is
    parallel to the dominant direction and no two lines come closer than ``min_gap`` m. Qualifying tiles are ranked by the number of such lines,
    then total lane length; fewer than ``n`` qualifying tiles is not an error (all are returned).
    """
    scored = []
    for t in tiles:
        side = t.bounds[2] - t.bounds[0]
        n_long = sum(1 for lane in t.lanes if lane.length >= min_line_fraction * side)
        if n_long < min_lines:
            continue
        _, share = direction_stats(t.lanes, max_angle_deg)
        if share < min_parallel_share or min_line_gap(t.lanes) < min_gap:
            continue
        scored.append((-n_long, -t.lane_length, t.id, t))
    scored.sort(key=lambda r: r[:3])
    return [r[3] for r in scored[:n]]
