"""Average Mapping Error and companion metrics (SPEC section 8).

``e_AME = sqrt(mean_i d_i^2)`` over the map's points, where ``d_i`` is the lateral error of point
``i``: its perpendicular distance to the nearest ground-truth lane polyline (exact
point-to-segment distance via :class:`~.geometry.SegmentIndex`, not the distance to the nearest
vertex, which is biased by the vertex spacing). A map given as polylines is first sampled every
``spacing`` metres, so the error is weighted by length, not by how many vertices a line has.

A policy could win on AME alone by returning almost nothing, so :func:`mapping_metrics` also
reports the per-lane errors, the symmetric Chamfer distance and the *coverage*: the share of
ground-truth lane length that lies within ``coverage_radius`` (0.5 m) of the map.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from .geometry import SegmentIndex, as_points
from .maps import LaneLine, lane_points


def _gt_index(ground_truth: list[LaneLine]) -> SegmentIndex:
    if not ground_truth:
        raise ValueError("AME: the ground truth has no lane lines")
    return SegmentIndex([lane.points for lane in ground_truth])


def _map_points(predicted, spacing: float) -> np.ndarray:
    if isinstance(predicted, np.ndarray):
        return as_points(predicted, "map points")
    return lane_points(list(predicted), spacing)[0]


def lateral_errors(points: np.ndarray, ground_truth: list[LaneLine]) -> tuple[np.ndarray, np.ndarray]:
    """Perpendicular distance ``(M,)`` of each point to the nearest GT lane, and that lane's index."""
    q = _gt_index(ground_truth).query(as_points(points, "map points"))
    return q.distance, q.line


def average_mapping_error(predicted, ground_truth: list[LaneLine], *, spacing: float = 0.5) -> float:
    """``e_AME`` in metres of a map (lane lines, or an ``(M, 2)`` point array) against ground truth.

    Returns ``nan`` for an empty map (there is no error to average; see coverage).
    """
    pts = _map_points(predicted, spacing)
    if len(pts) == 0:
        _gt_index(ground_truth)
        return math.nan
    d, _ = lateral_errors(pts, ground_truth)
    return float(np.sqrt(np.mean(d**2)))


def mapping_metrics(predicted, ground_truth: list[LaneLine], *, spacing: float = 0.5,
                    coverage_radius: float = 0.5) -> dict:
    """AME, per-lane RMSE, Chamfer distance and coverage of a map against ground truth.

    Returns a dict: ``ame`` (m, nan when empty), ``n_points``, ``per_lane`` ({GT lane id: {rmse,
    n_points}} for the lanes that received points), ``chamfer`` (mean of the two directed mean
    distances, nan when empty), ``coverage`` (0..1 of GT length), ``map_length`` and ``gt_length`` (m).
    """
    gt_idx = _gt_index(ground_truth)
    pts = _map_points(predicted, spacing)
    gt_pts, _ = lane_points(ground_truth, spacing)
    gt_length = float(sum(lane.length for lane in ground_truth))
    out = {"ame": math.nan, "n_points": int(len(pts)), "per_lane": {}, "chamfer": math.nan,
           "coverage": 0.0, "map_length": 0.0, "gt_length": round(gt_length, 3)}
    if not isinstance(predicted, np.ndarray):
        out["map_length"] = round(float(sum(lane.length for lane in predicted)), 3)
    if len(pts) == 0:
        return out
    q = gt_idx.query(pts)
    out["ame"] = float(np.sqrt(np.mean(q.distance**2)))
    for i, lane in enumerate(ground_truth):
        m = q.line == i
        if m.any():
            out["per_lane"][lane.id] = {"rmse": float(np.sqrt(np.mean(q.distance[m] ** 2))), "n_points": int(m.sum())}
    if isinstance(predicted, np.ndarray):  # a bare point set: distance to its nearest point
        d_back = cKDTree(pts).query(gt_pts)[0]
    else:
        d_back = SegmentIndex([lane.points for lane in predicted]).query(gt_pts).distance
    out["chamfer"] = float(0.5 * (q.distance.mean() + d_back.mean()))
    out["coverage"] = float((d_back <= coverage_radius).mean()) if len(gt_pts) else 0.0
    return out
