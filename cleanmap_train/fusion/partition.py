"""Link areas of a fusion job: the local maps grouped by their link area, and each area's share of
the prior map and of the ground truth.

A local map names its link area (``LocalMap.link_area``). A link area's prior lanes are those with
a point within ``margin`` metres of the box around its local maps' points, and, where the prior
says which link area a lane belongs to (a GeoJSON prior's ``link_area`` property), only its own.
A prior lane near two link areas goes to the first (in the order the local maps list them), with
a note, so that every prior lane is updated by one link area only. Ground-truth lanes go to every
area they come near (they are only measured against). A link area whose local maps hold no point
has no box: it is listed in ``Partition.skipped`` with the reason. A local map whose points are
those of a local map of another link area (one traversal listed twice, the second time under a
renamed area or id) would be fused into both, its lanes counted twice: it gets a note naming both.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from .maps import LaneLine, LinkArea, LocalMap


@dataclass
class Partition:
    """The link areas to fuse, which link area took each prior lane, the skipped areas and notes."""

    areas: list[LinkArea]
    claimed: dict[str, str]  # prior lane id -> link area id
    skipped: dict[str, str] = field(default_factory=dict)  # link area id -> why
    notes: list[str] = field(default_factory=list)

    def unclaimed(self, prior: list[LaneLine]) -> list[LaneLine]:
        """The prior lanes no link area took (they stay as they are)."""
        return [lane for lane in prior if lane.id not in self.claimed]


def _near(lane: LaneLine, lo: np.ndarray, hi: np.ndarray) -> bool:
    return bool(((lane.points >= lo) & (lane.points <= hi)).all(axis=1).any())


def group_local_maps(local_maps: list[LocalMap]) -> dict[str, list[LocalMap]]:
    """Local maps by link area id, areas in order of first appearance."""
    by_area: dict[str, list[LocalMap]] = {}
    for m in local_maps:
        by_area.setdefault(m.link_area, []).append(m)
    return by_area


def _copies_across_areas(local_maps: list[LocalMap]) -> list[str]:
    """A note per local map whose points repeat a local map of another link area."""
    first: dict[bytes, LocalMap] = {}
    notes = []
    for m in local_maps:
        pts = np.ascontiguousarray(np.asarray(m.points, dtype=np.float64))
        if not len(pts):
            continue
        key = hashlib.sha256(pts.tobytes()).digest()
        seen = first.setdefault(key, m)
        if seen is not m and seen.link_area != m.link_area:
            notes.append(f"local map {m.id} (link area {m.link_area}) has the points of local map {seen.id} (link "
                         f"area {seen.link_area}): one traversal in two link areas is fused into both and its lanes "
                         "count twice; give each traversal once")
    return notes


def partition_link_areas(prior: list[LaneLine], local_maps: list[LocalMap], *,
                         prior_area: dict[str, str] | None = None, ground_truth: list[LaneLine] | None = None,
                         margin: float = 20.0) -> Partition:
    """The job's :class:`~.maps.LinkArea` s (module docstring); ``prior_area`` maps a prior lane
    id to its link area where the prior says so."""
    if not 0 <= margin < float("inf"):  # NaN too: no prior lane would take part, every fused lane "added"
        raise ValueError(f"margin must be >= 0 m, got {margin} (a finite number of metres)")
    prior_area = prior_area or {}
    part = Partition([], {})
    part.notes.extend(_copies_across_areas(local_maps))
    for area_id, maps in group_local_maps(local_maps).items():
        pts = [m.points for m in maps if len(m.points)]
        if not pts:
            part.skipped[area_id] = f"its {len(maps)} local map(s) hold no points"
            continue
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0) - margin, allp.max(axis=0) + margin
        mine = [lane for lane in prior if prior_area.get(lane.id, area_id) == area_id and _near(lane, lo, hi)]
        for lane in mine:
            if lane.id in part.claimed:
                part.notes.append(f"prior lane {lane.id} lies in link areas {part.claimed[lane.id]} and {area_id}; "
                                  f"the update of {part.claimed[lane.id]} is kept")
        mine = [lane for lane in mine if lane.id not in part.claimed]
        part.claimed.update({lane.id: area_id for lane in mine})
        gt = [lane for lane in ground_truth if _near(lane, lo, hi)] if ground_truth else None
        part.areas.append(LinkArea(area_id, mine, maps, gt))
    return part
