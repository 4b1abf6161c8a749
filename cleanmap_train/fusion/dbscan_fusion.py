"""DBSCAN fusion of aligned lane points into lane polylines (docs/method.md, DBSCAN fusion).

The aligned points of the selected local maps, and the prior map's lane points as the paper
does, are clustered with ``sklearn.cluster.DBSCAN(algorithm="kd_tree")``; noise is dropped and
every cluster that holds at least ``min_local_points`` local-map points gives lane lines.
Prior points help connect clusters and confirm lanes: a fused lane line with no prior point
within ``link_distance`` (a lane the prior does not know, or a false detection) must be built
from the points of ``min_maps_new_lane`` distinct local maps (2: a false streak, a shadow or a
tar seam, shows in one traversal; a real unmapped line in every one that passes). A policy that
fuses fewer maps than that (CleanMAP's Seq1) has no second map to confirm a new line; without a
rule for it, it could never add one. Then every selected map must see it (``n_selected``) and the
line must be at least ``single_map_new_lane_length`` long (10 m: false detections are short
streaks, the simulator's are 2-8 m; a line missing from the prior runs through the link area).
Support is counted per lane line, not per cluster, so that a fragment chained to a real lane does
not borrow its support.
The lane's geometry comes from the local-map points only, so that an out-of-date prior cannot
pull the fused lane towards itself.

``min_samples`` counts points of all the fused maps. One local map holds about 2 points per
metre of line, so a line seen by a single map puts about 5 points in DBSCAN's 2.4 m window: on
the threshold, and the voxel approximation below loses some of them. With fewer than three
maps selected the threshold is therefore ``min(min_samples, 2 + n_selected)``.

``eps`` follows the point density when not fixed: ``eps_scale`` times the median distance to
the ``min_samples``-th neighbour, clipped to ``[eps_min, eps_max]`` (``eps_max`` stays below half
a lane width so that neighbouring lanes do not merge).

Memory guard: sklearn's DBSCAN holds every point's eps-neighbourhood at once, which blows up on
dense clouds (10^6 points with hundreds of neighbours each). Points are first binned on a grid of
side ``voxel_fraction * eps``; DBSCAN runs on the occupied cells' centroids with the cell counts
as ``sample_weight`` (so ``min_samples`` still counts points), and each point takes its cell's
label. The cost is then bounded by the area the lanes cover, not by the number of points. It is
an approximation: a centroid stands within ``0.35 * eps`` of its cell's points (half the cell
diagonal at the default ``voxel_fraction = 0.5``), so neighbourhoods are exact only up to that.

A cluster becomes polylines by ordering its points along their principal direction (numpy
SVD) in bins of ``bin_length`` metres and tracking lines through the bins: points join the
nearest track that passes within ``link_distance``, the rest start new tracks where their
lateral offsets are more than ``line_gap`` apart (DBSCAN is single-linkage: a few noisy points
between two lanes chain them into one cluster, which must still give two lane lines). Each
track takes the median lateral position per bin, splits where no points fall for ``max_gap``
metres, is smoothed with a moving average and dropped when shorter than ``min_lane_length``.
Clusters that curve by more than about 60 degrees inside one link area are not ordered
correctly by this rule (the link areas here are road segments).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from .geometry import SegmentIndex, as_points, polyline_length, principal_axes
from .maps import LaneLine

PRIOR_SOURCE = -1  # source label of prior-map points


@dataclass(frozen=True)
class DBSCANFusionConfig:
    """DBSCAN fusion settings (metres)."""

    eps: float | None = None  # fixed eps; None: from the point density
    eps_scale: float = 2.0  # eps holds ~2x the points that min_samples asks for, on average
    eps_min: float = 0.3
    eps_max: float = 1.2  # below half of a 3.5 m lane width, with room for lateral noise
    min_samples: int = 5
    voxel_fraction: float = 0.5  # grid cell side as a fraction of eps (memory guard)
    include_prior: bool = True  # cluster the prior map's points too (the paper's setting)
    prior_spacing: float = 0.5  # m, sampling of prior lanes into points
    min_local_points: int = 5  # local-map points a cluster needs to become a lane
    min_maps_new_lane: int = 2  # local maps that must see a lane line with no prior point near it
    single_map_new_lane_length: float = 10.0  # m: a new line seen by the only selected map must be this long
    bin_length: float = 1.0  # m, vertex spacing of fused polylines
    min_bin_points: int = 2
    line_gap: float = 1.0  # m: lateral gap inside a bin that separates two new lines of one cluster
    link_distance: float = 0.8  # m: points this close to a track's predicted position continue it
    max_gap: float = 3.0  # m without points that splits a lane
    smoothing_window: int = 3  # bins, moving average of the lateral position
    min_lane_length: float = 3.0  # m
    density_sample: int = 5000  # points used to estimate the density

    def __post_init__(self):
        if self.eps is not None and self.eps <= 0:
            raise ValueError(f"eps must be positive, got {self.eps}")
        if not 0 < self.eps_min <= self.eps_max:
            raise ValueError(f"need 0 < eps_min <= eps_max, got {self.eps_min}, {self.eps_max}")
        if self.min_samples < 1 or self.min_local_points < 1:
            raise ValueError("min_samples and min_local_points must be >= 1")
        if not 0 < self.voxel_fraction <= 1:
            raise ValueError(f"voxel_fraction must be in (0, 1], got {self.voxel_fraction}")


@dataclass
class FusionOutput:
    """Result of :func:`fuse_points`.

    ``labels (N,)`` is the cluster of every input point (-1 noise); ``lanes`` the fused lane
    lines, each with ``support[i]`` = the number of distinct local maps among the points it was
    built from.
    """

    lanes: list[LaneLine]
    labels: np.ndarray
    eps: float
    n_clusters: int
    n_noise: int
    support: list[int] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"eps": round(self.eps, 4), "n_clusters": self.n_clusters, "n_noise": self.n_noise,
                "n_lanes": len(self.lanes), "support": self.support}


def estimate_eps(points: np.ndarray, config: DBSCANFusionConfig, rng: np.random.Generator | None = None) -> float:
    """Density-based eps (see the module docstring); ``config.eps`` when that is fixed."""
    if config.eps is not None:
        return float(config.eps)
    p = as_points(points)
    if len(p) <= config.min_samples:
        return float(config.eps_max)
    rng = rng or np.random.default_rng(0)
    sample = p if len(p) <= config.density_sample else p[rng.choice(len(p), config.density_sample, replace=False)]
    d, _ = cKDTree(p).query(sample, k=config.min_samples + 1)
    return float(np.clip(config.eps_scale * np.median(d[:, -1]), config.eps_min, config.eps_max))


def _voxel_dbscan(points: np.ndarray, eps: float, min_samples: int, voxel: float) -> np.ndarray:
    """DBSCAN labels of ``points`` computed on voxel centroids weighted by their counts."""
    cells = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    key = cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1]  # one integer per cell: a fast 1D unique
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    centroids = np.zeros((len(counts), 2))
    np.add.at(centroids, inverse, points)
    centroids /= counts[:, None]
    labels = DBSCAN(eps=eps, min_samples=min_samples, algorithm="kd_tree").fit(
        centroids, sample_weight=counts).labels_
    return labels[inverse]


def _sorted_median(a: np.ndarray) -> float:
    """Median of an already sorted 1D array (np.median's overhead dominates on tiny arrays)."""
    m = len(a) // 2
    return float(a[m] if len(a) % 2 else 0.5 * (a[m - 1] + a[m]))


def _track_lines(s: np.ndarray, lat: np.ndarray, config: DBSCANFusionConfig
                 ) -> list[tuple[np.ndarray, np.ndarray, list[np.ndarray]]]:
    """Line tracks through points given in a cluster's principal frame ``(s, lat)``.

    Bins of ``bin_length`` are visited along ``s``. Each point of a bin joins the nearest live
    track (one that ended less than ``max_gap`` before) if it lies within ``link_distance`` of the
    track's last lateral position; a track that gets at least ``min_bin_points`` points continues
    with their mean along-road and median lateral position. The remaining points split into
    groups wherever two sorted lateral neighbours are more than ``line_gap`` apart, and each group
    of ``min_bin_points`` or more starts a new track. Returns per track the arrays ``(s, lat)``,
    ordered along ``s``, and per step the indices of the input points it took. (No slope
    extrapolation: one bin hijacked by a dense crossing streak would send it astray; lines within
    20 degrees of the principal direction drift less than 0.4 m per 1 m bin.)
    """
    b = np.floor((s - s.min()) / config.bin_length).astype(np.int64)
    order = np.lexsort((lat, b))
    b, s, lat = b[order], s[order], lat[order]
    _, start, count = np.unique(b, return_index=True, return_counts=True)
    ts: list[list[float]] = []
    tl: list[list[float]] = []
    tm: list[list[np.ndarray]] = []
    for i0, k in zip(start, count, strict=True):
        ss, ls, ids = s[i0:i0 + k], lat[i0:i0 + k], order[i0:i0 + k]  # sorted by lateral offset
        here = float(ss.mean())
        live = [t for t in range(len(ts)) if here - ts[t][-1] <= config.max_gap]
        free = np.ones(k, dtype=bool)
        if live:
            d = np.abs(ls[:, None] - np.asarray([tl[t][-1] for t in live])[None, :])
            nearest = np.argmin(d, axis=1)
            ok = d[np.arange(k), nearest] <= config.link_distance
            for j, t in enumerate(live):
                sel = ok & (nearest == j)
                if sel.sum() >= config.min_bin_points:
                    ts[t].append(float(ss[sel].mean()))
                    tl[t].append(_sorted_median(ls[sel]))
                    tm[t].append(ids[sel])
                    free &= ~sel
        if free.sum() >= config.min_bin_points:
            fs, fl, fi = ss[free], ls[free], ids[free]
            cuts = np.flatnonzero(np.diff(fl) > config.line_gap) + 1
            for gs, gl, gi in zip(np.split(fs, cuts), np.split(fl, cuts), np.split(fi, cuts), strict=True):
                if len(gl) >= config.min_bin_points:
                    ts.append([float(gs.mean())])
                    tl.append([_sorted_median(gl)])
                    tm.append([gi])
    return [(np.array(a), np.array(c), m) for a, c, m in zip(ts, tl, tm, strict=True)]


def _cluster_lines(p: np.ndarray, config: DBSCANFusionConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(polyline (K, 2), indices of the points of p it was built from)`` per lane line."""
    if len(p) < 2:
        return []
    c, u, n = principal_axes(p)
    out = []
    for ts, tl, members in _track_lines((p - c) @ u, (p - c) @ n, config):
        cut = np.flatnonzero(np.diff(ts) > config.max_gap) + 1
        bounds = np.split(np.arange(len(ts)), cut)
        for steps in bounds:
            seg_s, seg_l = ts[steps], tl[steps]
            if len(seg_s) < 2 or seg_s[-1] - seg_s[0] < config.min_lane_length:
                continue
            if config.smoothing_window > 1 and len(seg_l) >= config.smoothing_window:
                inner = uniform_filter1d(seg_l, config.smoothing_window, mode="nearest")
                seg_l = np.concatenate([[seg_l[0]], inner[1:-1], [seg_l[-1]]])
            out.append((c + np.outer(seg_s, u) + np.outer(seg_l, n), np.concatenate([members[i] for i in steps])))
    return out


def fuse_points(points: np.ndarray, source: np.ndarray, config: DBSCANFusionConfig = DBSCANFusionConfig(),
                *, lane_type: str = "fused", n_selected: int | None = None) -> FusionOutput:
    """Cluster lane points and turn the clusters into lane lines.

    Args:
        points: ``(N, 2)`` aligned lane points of the selected local maps (and the prior).
        source: ``(N,)`` which local map each point came from (0, 1, ...), or
            :data:`PRIOR_SOURCE` for prior-map points.
        n_selected: how many local maps the policy selected (default: the distinct sources);
            a new line needs ``min(min_maps_new_lane, n_selected)`` of them (module docstring).
    Returns:
        :class:`FusionOutput`; empty (no lanes) when there are no points or only noise.
    """
    p = as_points(points, "fusion points")
    src = np.asarray(source).reshape(-1)
    if src.shape != (len(p),):
        raise ValueError(f"fuse_points: {len(src)} source labels for {len(p)} points")
    if len(p) == 0 or not (src != PRIOR_SOURCE).any():
        return FusionOutput([], np.full(len(p), -1), float(config.eps or config.eps_max), 0, len(p))
    if n_selected is None:
        n_selected = len(np.unique(src[src != PRIOR_SOURCE]))
    need = max(1, min(config.min_maps_new_lane, n_selected))
    min_samples = max(1, min(config.min_samples, 2 + n_selected))
    if min_samples != config.min_samples:
        config = replace(config, min_samples=min_samples)
    eps = estimate_eps(p, config)
    labels = _voxel_dbscan(p, eps, config.min_samples, config.voxel_fraction * eps)
    lanes, support = [], []
    cluster_ids = np.unique(labels[labels >= 0])
    for k in cluster_ids:
        member = labels == k
        local = member & (src != PRIOR_SOURCE)
        if local.sum() < config.min_local_points:
            continue
        lines = _cluster_lines(p[local], config)
        if not lines:
            continue
        # support is judged per lane line, not per cluster: a fragment chained to a real lane
        # must not borrow that lane's maps or prior points
        local_src = src[local]
        prior_pts = p[member & (src == PRIOR_SOURCE)]
        near_prior = None
        if len(prior_pts):
            q = SegmentIndex([line for line, _ in lines], max_piece=config.bin_length).query(prior_pts)
            near_prior = set(q.line[q.distance <= config.link_distance].tolist())
        for i, (line, members) in enumerate(lines):
            n_maps = len(np.unique(local_src[members]))
            known = near_prior is not None and i in near_prior
            if not known and (n_maps < need or (need == 1 and config.min_maps_new_lane > 1
                                                and polyline_length(line) < config.single_map_new_lane_length)):
                continue
            lanes.append(LaneLine(f"fused:{len(lanes)}", line, lane_type))
            support.append(int(n_maps))
    return FusionOutput(lanes, labels, eps, len(cluster_ids), int((labels < 0).sum()), support)
