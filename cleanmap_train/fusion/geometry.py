"""Polyline geometry in metres for map fusion and the AME.

Lane lines are 2D polylines ``(N, 2)`` in a local metric frame. The one non-trivial piece is
:class:`SegmentIndex`: the exact perpendicular point-to-polyline distance for many points at once
(the unbiased lateral error of the AME; the distance to the nearest *vertex* is biased by
the vertex spacing). Segments are split into pieces no longer than ``max_piece`` (which does not
change the geometry), the piece midpoints go into a ``scipy.spatial.cKDTree``, and for each query
point the ``k`` nearest pieces are measured exactly. The answer is certified exact when the best
distance is at most ``d_k - h`` (``d_k`` the k-th midpoint distance, ``h`` the largest half piece):
no other piece can be closer. Points that fail the certificate are re-queried over every piece
whose midpoint lies within ``best + h``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


def as_points(points, name: str = "points", *, dims: int = 2) -> np.ndarray:
    """``points`` as a finite float64 array ``(N, dims)``; a clear ``ValueError`` otherwise."""
    a = np.asarray(points, dtype=np.float64)
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, dims)
    if a.ndim != 2 or a.shape[1] < dims:
        raise ValueError(f"{name}: expected an array of shape (N, {dims}), got {a.shape}")
    a = a[:, :dims]
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise ValueError(f"{name}: row {int(np.flatnonzero(bad)[0])} is not finite: {a[bad][0].tolist()}")
    return a


def segment_lengths(polyline: np.ndarray) -> np.ndarray:
    """Lengths ``(N-1,)`` of the segments of a polyline ``(N, 2)``."""
    return np.linalg.norm(np.diff(polyline, axis=0), axis=1)


def polyline_length(polyline: np.ndarray) -> float:
    """Length of a polyline ``(N, 2)`` in metres."""
    return float(segment_lengths(np.asarray(polyline, dtype=np.float64)).sum())


def resample_polyline(polyline: np.ndarray, spacing: float, *, phase: float = 0.0) -> np.ndarray:
    """Points every ``spacing`` metres along a polyline ``(N, 2)`` (plus its last vertex).

    ``phase`` in ``[0, spacing)`` shifts the first sample along the line (the first vertex is then
    not included); used by the simulator so that two traversals never sample the same spots.
    """
    if spacing <= 0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    p = np.asarray(polyline, dtype=np.float64)
    if len(p) < 2:
        return p.copy()
    s = np.concatenate([[0.0], np.cumsum(segment_lengths(p))])
    total = s[-1]
    if total == 0:
        return p[:1].copy()
    stations = np.arange(phase % spacing, total, spacing)
    if len(stations) == 0 or total - stations[-1] > 1e-9:
        stations = np.append(stations, total)
    return np.column_stack([np.interp(stations, s, p[:, d]) for d in range(p.shape[1])])


def polyline_tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangents ``(N, 2)`` at the vertices of a polyline (central differences)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return np.tile([1.0, 0.0], (len(p), 1))
    d = np.gradient(p, axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    n[n == 0] = 1.0
    return d / n


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid ``(2,)``, principal direction ``(2,)`` and normal ``(2,)`` of points (numpy SVD)."""
    p = as_points(points)
    if len(p) == 0:
        raise ValueError("principal_axes: no points")
    c = p.mean(axis=0)
    if len(p) == 1:
        return c, np.array([1.0, 0.0]), np.array([0.0, 1.0])
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    u = vt[0] / np.linalg.norm(vt[0])
    if u[0] < 0 or (u[0] == 0 and u[1] < 0):  # deterministic sign
        u = -u
    return c, u, np.array([-u[1], u[0]])


def clip_polyline_to_box(polyline: np.ndarray, box: tuple[float, float, float, float]) -> list[np.ndarray]:
    """Pieces of a polyline inside the axis-aligned ``box = (xmin, ymin, xmax, ymax)``.

    Each segment is clipped with the Liang-Barsky parameters; consecutive clipped segments that
    touch are joined, so a line that leaves and re-enters the box gives two pieces.
    """
    p = np.asarray(polyline, dtype=np.float64)[:, :2]
    xmin, ymin, xmax, ymax = box
    pieces: list[list[np.ndarray]] = []
    current: list[np.ndarray] = []
    for a, b in zip(p[:-1], p[1:], strict=True):
        d = b - a
        t0, t1 = 0.0, 1.0
        inside = True
        for pk, qk in ((-d[0], a[0] - xmin), (d[0], xmax - a[0]), (-d[1], a[1] - ymin), (d[1], ymax - a[1])):
            if pk == 0:
                if qk < 0:
                    inside = False
                    break
                continue
            r = qk / pk
            if pk < 0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 > t1:
                inside = False
                break
        if not inside:
            if current:
                pieces.append(current)
                current = []
            continue
        ca, cb = a + t0 * d, a + t1 * d
        if current and abs(current[-1][0] - ca[0]) <= 1e-9 and abs(current[-1][1] - ca[1]) <= 1e-9:
            current.append(cb)
        else:
            if current:
                pieces.append(current)
            current = [ca, cb]
        if t1 < 1.0:
            pieces.append(current)
            current = []
    if current:
        pieces.append(current)
    out = []
    for piece in pieces:
        arr = np.array(piece)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(arr, axis=0), axis=1) > 1e-9])
        arr = arr[keep]
        if len(arr) >= 2:
            out.append(arr)
    return out


@dataclass
class NearestSegment:
    """Answer of :meth:`SegmentIndex.query` for ``M`` points.

    Attributes:
        distance: ``(M,)`` perpendicular distance to the nearest polyline (metres).
        line: ``(M,)`` index of that polyline in the index's input order.
        foot: ``(M, 2)`` the closest point on it.
        tangent: ``(M, 2)`` unit direction of the segment that holds the foot point.
        interior: ``(M,)`` True where the foot lies strictly inside the polyline (not an end cap).
    """

    distance: np.ndarray
    line: np.ndarray
    foot: np.ndarray
    tangent: np.ndarray
    interior: np.ndarray


class SegmentIndex:
    """Exact nearest-segment queries over a set of polylines (see the module docstring)."""

    def __init__(self, polylines: Sequence[np.ndarray], *, max_piece: float = 1.0, k: int = 8):
        starts, ends, lines, at_start, at_end = [], [], [], [], []
        for i, pl in enumerate(polylines):
            p = np.asarray(pl, dtype=np.float64)[:, :2]
            if len(p) < 2:
                continue
            a, b = p[:-1], p[1:]
            length = np.linalg.norm(b - a, axis=1)
            keep = length > 0
            a, b, length = a[keep], b[keep], length[keep]
            if len(a) == 0:
                continue
            n = np.maximum(1, np.ceil(length / max_piece).astype(int))
            seg = np.repeat(np.arange(len(a)), n)
            j = np.concatenate([np.arange(m) for m in n])
            frac0, frac1 = j / n[seg], (j + 1) / n[seg]
            d = b - a
            starts.append(a[seg] + frac0[:, None] * d[seg])
            ends.append(a[seg] + frac1[:, None] * d[seg])
            lines.append(np.full(len(seg), i))
            first = np.zeros(len(seg), bool)
            first[0] = True
            last = np.zeros(len(seg), bool)
            last[-1] = True
            at_start.append(first)
            at_end.append(last)
        self.n_lines = len(polylines)
        if not starts:
            self.a = np.zeros((0, 2))
            self.tree = None
            return
        self.a = np.concatenate(starts)
        self.b = np.concatenate(ends)
        self.line = np.concatenate(lines)
        self.is_first = np.concatenate(at_start)
        self.is_last = np.concatenate(at_end)
        self.d = self.b - self.a
        self.len2 = np.einsum("ij,ij->i", self.d, self.d)
        self.half = float(np.sqrt(self.len2.max()) / 2)
        self.tree = cKDTree((self.a + self.b) / 2)
        self.k = int(min(k, len(self.a)))

    @property
    def empty(self) -> bool:
        return self.tree is None

    def _measure(self, pts: np.ndarray, cand: np.ndarray):
        """Distances from ``pts (M, 2)`` to candidate pieces ``cand (M, K)``."""
        a, d = self.a[cand], self.d[cand]
        t = np.einsum("mkj,mkj->mk", pts[:, None, :] - a, d) / self.len2[cand]
        t = np.clip(t, 0.0, 1.0)
        foot = a + t[..., None] * d
        dist = np.linalg.norm(pts[:, None, :] - foot, axis=2)
        return dist, t, foot

    def query(self, points) -> NearestSegment:
        """Nearest polyline of every point ``(M, 2)``; raises ``ValueError`` on an empty index."""
        pts = as_points(points)
        if self.empty:
            raise ValueError("SegmentIndex.query: the index holds no segment")
        m = len(pts)
        if m == 0:
            z = np.zeros(0)
            return NearestSegment(z, z.astype(int), np.zeros((0, 2)), np.zeros((0, 2)), z.astype(bool))
        dk, cand = self.tree.query(pts, k=self.k)
        if self.k == 1:
            dk, cand = dk[:, None], cand[:, None]
        dist, t, foot = self._measure(pts, cand)
        best = np.argmin(dist, axis=1)
        rows = np.arange(m)
        piece = cand[rows, best]
        out_d, out_t, out_foot = dist[rows, best], t[rows, best], foot[rows, best]
        unsure = np.flatnonzero(out_d > dk[:, -1] - self.half + 1e-12) if self.k < len(self.a) else []
        for i in unsure:
            c = np.asarray(self.tree.query_ball_point(pts[i], out_d[i] + self.half + 1e-9), dtype=int)
            if len(c) == 0:
                continue
            di, ti, fi = self._measure(pts[i : i + 1], c[None, :])
            j = int(np.argmin(di[0]))
            if di[0, j] < out_d[i]:
                piece[i], out_d[i], out_t[i], out_foot[i] = c[j], di[0, j], ti[0, j], fi[0, j]
        tangent = self.d[piece] / np.sqrt(self.len2[piece])[:, None]
        interior = ~((self.is_first[piece] & (out_t <= 0.0)) | (self.is_last[piece] & (out_t >= 1.0)))
        return NearestSegment(out_d, self.line[piece], out_foot, tangent, interior)
