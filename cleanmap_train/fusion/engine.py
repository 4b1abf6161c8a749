"""Where link areas are fused: one after another in this process (``serial``), or as Ray tasks on a
local Ray or a Ray cluster (``ray``).

Every link area is fused on its own (docs/method.md, Fusion policies to AME: select, align, fuse
and update one link area), so a map of many link areas is an embarrassingly parallel job.
:func:`run_areas` calls ``fn(area)`` for each area and returns one :class:`AreaOutcome` per area,
in input order. An area whose ``fn`` raises becomes a failed outcome that names the area and the
error, and every other area still runs; both engines run the same per-area wrapper
(:func:`attempt`), so they return the same outcomes.

The Ray engine sends the areas in batches (a few per task, so that task overhead stays small next
to the fusion work) and keeps at most a few batches per CPU in flight. A batch whose task dies
(a worker crash, after Ray's own retries, or ``fn`` that a worker cannot import) marks each of
its areas failed with the cause. ``fn`` and the areas
must be picklable, and every node of a cluster needs ``cleanmap_train`` installed.

Ray is an optional extra, ``pip install 'cleanmap_train[ray]'``, imported only by the Ray engine
(:mod:`cleanmap_train.ray_cluster` starts or joins it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from ..ray_cluster import check_engine, ray_error_cause, ray_session

#: Batches in flight per CPU of the Ray cluster.
IN_FLIGHT_PER_CPU = 2
#: The most areas in one Ray task.
MAX_BATCH = 64


@dataclass(frozen=True)
class AreaOutcome:
    """One area's fusion: its ``result``, or the ``error`` (``"Type: message"``) it raised."""

    area_id: str
    result: Any = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def failure_json(self) -> dict:
        return {"link_area": self.area_id, "error": self.error}


def attempt(fn: Callable[[Any], Any], area_id: str, area) -> AreaOutcome:
    """``fn(area)`` as an outcome: an exception becomes the area's error, never the caller's."""
    try:
        return AreaOutcome(area_id, fn(area))
    except Exception as e:  # one area's failure is recorded; the others go on
        return AreaOutcome(area_id, error=f"{type(e).__name__}: {e}")


def run_batch(fn: Callable[[Any], Any], batch: list[tuple[str, Any]]) -> list[AreaOutcome]:
    """:func:`attempt` on each ``(area_id, area)`` of a batch (the body of one Ray task)."""
    return [attempt(fn, area_id, area) for area_id, area in batch]


def batch_size(n_areas: int, n_cpus: int) -> int:
    """Areas per Ray task: about ``4 * IN_FLIGHT_PER_CPU`` tasks per CPU, 1 to :data:`MAX_BATCH`."""
    return max(1, min(MAX_BATCH, math.ceil(n_areas / (4 * IN_FLIGHT_PER_CPU * max(n_cpus, 1)))))


def _run_ray(fn, items: list[tuple[str, Any]], address, num_cpus, size: int | None) -> list[AreaOutcome]:
    with ray_session(address, num_cpus) as ray:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        size = size or batch_size(len(items), cpus)
        batches = [items[i:i + size] for i in range(0, len(items), size)]
        task = ray.remote(run_batch)
        fn_ref = ray.put(fn)
        out: list[list[AreaOutcome] | None] = [None] * len(batches)
        pending: dict[Any, int] = {}
        nxt = 0
        while nxt < len(batches) or pending:
            while nxt < len(batches) and len(pending) < IN_FLIGHT_PER_CPU * cpus:
                pending[task.remote(fn_ref, batches[nxt])] = nxt
                nxt += 1
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            b = pending.pop(ref)
            try:
                out[b] = ray.get(ref)
            except ray.exceptions.RayError as e:
                msg = f"{type(e).__name__}: {ray_error_cause(e)}"
                out[b] = [AreaOutcome(area_id, error=msg) for area_id, _ in batches[b]]
        return [o for batch in out for o in batch]


def run_areas(fn: Callable[[Any], Any], areas: Sequence, *, ids: Sequence[str] | None = None,
              engine: str = "serial", address: str | None = None, num_cpus: int | None = None,
              batch: int | None = None) -> list[AreaOutcome]:
    """``fn(area)`` for every area, as :class:`AreaOutcome` s in the order of ``areas``.

    ``ids`` name the areas in the outcomes (default: each area's ``id``). ``engine="serial"`` runs
    them in this process; ``engine="ray"`` as Ray tasks, on the Ray session already open in this
    process, else on the cluster at ``address``, else on a new local Ray of ``num_cpus`` CPUs
    (:func:`ray_session`); ``batch`` areas per task (default :func:`batch_size`).
    """
    check_engine(engine, address, num_cpus)
    ids = [str(a.id) for a in areas] if ids is None else [str(i) for i in ids]
    if len(ids) != len(areas):
        raise ValueError(f"{len(ids)} ids for {len(areas)} areas")
    items = list(zip(ids, areas, strict=True))
    if engine == "serial" or not items:
        return run_batch(fn, items)
    return _run_ray(fn, items, address, num_cpus, batch)
