"""Fusion of a whole map: partition the job into link areas, fuse each, assemble the updated map.

:func:`fuse_map` splits the local maps and the prior into link areas (:mod:`.partition`), fuses
every link area with one selection policy (:func:`.pipeline.fuse_link_area`, docs/method.md,
Fusion policies to AME) on an engine (:mod:`.engine`: this process, or Ray tasks), and joins the
results into one updated map: each link area's updated lanes (a lane an area added is named
``AREA/LANE``, ids stay unique across areas), and the prior lanes no area took. A link area that
failed (its fusion raised, or its local maps hold no point) is recorded with its error and keeps
its prior lanes as they are (status ``failed``); every other area's result is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

from .engine import AreaOutcome, run_areas
from .maps import LaneLine, LocalMap, MapChange
from .partition import Partition, partition_link_areas
from .pipeline import FusionConfig, LinkAreaResult, fuse_link_area
from .selection import SelectionPolicy

#: ``status`` of a lane that no link area took, and of one whose link area failed.
NOT_IN_A_LINK_AREA = "not in a link area"
FAILED = "failed"


@dataclass
class MapFusion:
    """The updated map (``lanes``, each with ``properties[lane.id]``: ``status`` and, when in one,
    ``link_area``), its changes, the per-area results and failures, and notes."""

    lanes: list[LaneLine]
    properties: dict[str, dict]
    changes: list[MapChange]
    results: dict[str, LinkAreaResult]
    failures: list[dict] = field(default_factory=list)  # {"link_area", "error"}: areas without points first
    notes: list[str] = field(default_factory=list)
    n_link_areas: int = 0

    @property
    def n_failed(self) -> int:
        return len(self.failures)


def _area_lanes(area_id: str, result: LinkAreaResult) -> tuple[list[LaneLine], dict[str, dict], list[MapChange]]:
    status = result.update.status
    lanes = [lane if status.get(lane.id) != "added" else LaneLine(f"{area_id}/{lane.id}", lane.points, lane.type)
             for lane in result.update.lanes]
    props = {lane.id: {"link_area": area_id, "status": status.get(lane.id.split("/", 1)[-1], "unchanged")}
             for lane in lanes}
    changes = [c if c.kind != "add" else MapChange("add", f"{area_id}/{c.lane_id}", geometry=c.geometry, note=c.note)
               for c in result.update.changes]
    return lanes, props, changes


def assemble(prior: list[LaneLine], part: Partition, outcomes: list[AreaOutcome]) -> MapFusion:
    """The updated map from the partition and the per-area outcomes (in ``part.areas`` order)."""
    failures = [{"link_area": a, "error": f"MapError: {why}"} for a, why in part.skipped.items()]
    out = MapFusion([], {}, [], {}, failures, list(part.notes), len(part.areas) + len(part.skipped))
    for area, o in zip(part.areas, outcomes, strict=True):
        if o.ok:
            lanes, props, changes = _area_lanes(area.id, o.result)
            out.results[area.id] = o.result
            out.changes += changes
        else:
            out.failures.append(o.failure_json())
            lanes = list(area.prior)
            props = {lane.id: {"link_area": area.id, "status": FAILED} for lane in lanes}
        out.lanes += lanes
        out.properties.update(props)
    untouched = part.unclaimed(prior)
    out.lanes += untouched
    out.properties.update({lane.id: {"status": NOT_IN_A_LINK_AREA} for lane in untouched})
    return out


def fuse_map(prior: list[LaneLine], local_maps: list[LocalMap], policy: SelectionPolicy,
             config: FusionConfig | None = None, *, prior_area: dict[str, str] | None = None,
             ground_truth: list[LaneLine] | None = None, margin: float = 20.0, engine: str = "serial",
             address: str | None = None, num_cpus: int | None = None) -> MapFusion:
    """Fuse every link area of the job (module docstring) on ``engine`` (:func:`.engine.run_areas`)."""
    part = partition_link_areas(prior, local_maps, prior_area=prior_area, ground_truth=ground_truth, margin=margin)
    fn = partial(fuse_link_area, policy=policy, config=config or FusionConfig())
    outcomes = run_areas(fn, part.areas, engine=engine, address=address, num_cpus=num_cpus)
    return assemble(prior, part, outcomes)
