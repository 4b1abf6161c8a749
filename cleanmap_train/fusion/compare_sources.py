"""Two confidence sources judged by the maps they pick (docs/method.md, "Fusion policies", "AME").

A distilled student is only as good as the local maps it makes the fusion choose. Given two
per-image confidence sources for the same simulated traversals (e.g. the teacher's and the
student's scores of the same rendered images), :func:`compare_sources` simulates the same link
areas once per source and seed (the simulator gives its confidence source a stream of its own, so
lane geometry, pose errors and image qualities are the same for both: only the confidences
differ), runs the same selection policies through ICP + DBSCAN fusion, and reports per policy:

* each source's AME: mean over (seed, link area) units with the 95 % bootstrap interval of
  :func:`.reproduce.summarise`, and the paired difference (other - reference) with its interval;
* ``pick_equal``: the share of units whose selected local maps are the same set (for ``seq1``: the
  same top-1 local map);
* ``pick_overlap``: the mean of |A ∩ B| / max(|A|, |B|) over the units (for ``seq3`` with at
  least three maps: |A ∩ B| / 3).

:func:`selection_agreement` is the pure part (lists of picks in, shares out).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .reproduce import ReproduceConfig, _row, find_map_link_areas, fuse_units, simulate_link_areas, summarise
from .simulator import ConfidenceSource
from .statistics import paired_difference


def selection_agreement(picks_a: Sequence[Sequence[str] | None], picks_b: Sequence[Sequence[str] | None]) -> dict:
    """How often two sources pick the same local maps, unit by unit.

    Args:
        picks_a, picks_b: per unit (seed, link area), the ids of the local maps each source's
            policy selected (None: the unit is missing for that source).
    Returns:
        ``n`` (units both have), ``pick_equal`` (share with the same set) and ``pick_overlap``
        (mean |A ∩ B| / max(|A|, |B|); 1 when both picked nothing); None values when ``n`` is 0.
    """
    if len(picks_a) != len(picks_b):
        raise ValueError(f"{len(picks_a)} and {len(picks_b)} units")
    equal, overlap = [], []
    for a, b in zip(picks_a, picks_b, strict=True):
        if a is None or b is None:
            continue
        sa, sb = set(a), set(b)
        equal.append(sa == sb)
        overlap.append(len(sa & sb) / max(len(sa), len(sb)) if sa or sb else 1.0)
    n = len(equal)
    return {"n": n, "pick_equal": float(np.mean(equal)) if n else None,
            "pick_overlap": float(np.mean(overlap)) if n else None}


def _rows(map_path, source: ConfidenceSource, seeds: Sequence[int], n_link_areas: int, maps_per_area: int,
          images_per_map: int, config: ReproduceConfig, engine: str) -> tuple[list[dict], list[dict]]:
    """One source's (seed, link area) rows (as :func:`.reproduce.reproduce` writes them) and failures."""
    _, search = find_map_link_areas(map_path, n_link_areas, config)
    units = []
    for s in seeds:
        built = simulate_link_areas(search.tiles, seed=s, maps_per_area=maps_per_area, images_per_map=images_per_map,
                                    config=config, confidence_source=source)
        units += [(s, a) for a, _ in built]
    outcomes = fuse_units(units, config, engine=engine)
    rows = [_row(s, a, o.result) for (s, a), o in zip(units, outcomes, strict=True) if o.ok]
    failures = [{"seed": s, **o.failure_json()} for (s, _), o in zip(units, outcomes, strict=True) if not o.ok]
    return rows, failures


def compare_sources(map_path, sources: Mapping[str, ConfidenceSource], *, seeds: Sequence[int] = (0,),
                    n_link_areas: int = 6, maps_per_area: int = 5, images_per_map: int = 10,
                    config: ReproduceConfig | None = None, engine: str = "serial") -> dict:
    """Run the same policies over the same link areas with each source; compare picks and AME.

    Args:
        map_path: the Lanelet2 map whose link areas are used (:func:`.reproduce.find_map_link_areas`).
        sources: name -> confidence source; the first is the reference (e.g. ``{"teacher": ...,
            "student": ...}``). A model-backed source is called in this process only.
        seeds, n_link_areas, maps_per_area, images_per_map, config, engine: as :func:`.reproduce.reproduce`.
    Returns:
        JSON data: ``reference``, ``policies``, ``seeds``, ``n_units``; per source ``ame`` (policy ->
        ``{mean, low, high, n}``), ``n_failed``; per other source ``versus_reference`` (policy ->
        ``pick_equal``, ``pick_overlap``, ``n``, ``ame_minus_reference`` (paired interval),
        ``ame_inside_reference_interval``); ``rows`` per source (the reproduce rows).
    """
    if len(sources) < 2:
        raise ValueError(f"compare_sources needs two or more sources, got {list(sources)}")
    config = config or ReproduceConfig()
    names = list(sources)
    reference = names[0]
    per = {name: _rows(map_path, src, list(seeds), n_link_areas, maps_per_area, images_per_map, config, engine)
           for name, src in sources.items()}
    keyed = {name: {(r["seed"], r["link_area"]): r for r in rows} for name, (rows, _) in per.items()}
    units = sorted(set.intersection(*(set(k) for k in keyed.values())), key=str)
    out = {"reference": reference, "policies": list(config.policies), "seeds": list(seeds), "n_units": len(units),
           "map": str(map_path), "sources": {}, "rows": {n: rows for n, (rows, _) in per.items()}}
    for name in names:
        rows = [keyed[name][u] for u in units]
        out["sources"][name] = {"ame": {p: s["ame"] for p, s in summarise(
            rows, config.policies, n_resamples=config.bootstrap_resamples).items()},
            "n_failed": len(per[name][1]), "failures": per[name][1]}
    ref_ame = out["sources"][reference]["ame"]
    for name in names[1:]:
        versus = {}
        for p in config.policies:
            a = [keyed[reference][u]["selected"].get(p) for u in units]
            b = [keyed[name][u]["selected"].get(p) for u in units]
            diff = paired_difference([keyed[name][u]["ame"].get(p) for u in units],
                                     [keyed[reference][u]["ame"].get(p) for u in units],
                                     n_resamples=config.bootstrap_resamples)
            mine, ref = out["sources"][name]["ame"][p], ref_ame[p]
            inside = (None if mine["mean"] is None or ref["low"] is None
                      else bool(ref["low"] <= mine["mean"] <= ref["high"]))
            versus[p] = {**selection_agreement(a, b), "ame_minus_reference": diff,
                         "ame_inside_reference_interval": inside}
        out["sources"][name]["versus_reference"] = versus
    return out


def comparison_markdown(result: dict, words: Mapping[str, str] | None = None) -> list[str]:
    """A table of :func:`compare_sources`' result: per source and policy AME [95 % interval]; per
    other source the seq-k pick agreement with the reference."""
    from .statistics import format_interval

    words = words or {}
    pols = result["policies"]
    ref = result["reference"]
    lines = [f"Mean AME (m) over {result['n_units']} (seed, link area) units, 95 % bootstrap interval; the same "
             f"simulated traversals for every source, only the confidences differ:", "",
             "| confidence source | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
    for name, s in result["sources"].items():
        label = f"{name}: {words[name]}" if name in words else name
        lines.append(f"| {label} | " + " | ".join(format_interval(s["ame"][p]) for p in pols) + " |")
    lines += ["", f"Picks against the {ref}'s (share of units with the same selected maps; mean overlap "
              "|A ∩ B| / max(|A|, |B|); AME inside the reference's interval):", "",
              "| source | policy | same pick | overlap | AME - reference [95 %] | inside |", "|---|---|---|---|---|---|"]

    def f(v):
        return "-" if v is None else f"{v:.3f}"

    for name, s in result["sources"].items():
        for p, v in (s.get("versus_reference") or {}).items():
            inside = "-" if v["ame_inside_reference_interval"] is None else ("yes" if v["ame_inside_reference_interval"]
                                                                             else "no")
            lines.append(f"| {name} | {p} | {f(v['pick_equal'])} | {f(v['pick_overlap'])} | "
                         f"{format_interval(v['ame_minus_reference'])} | {inside} |")
    return lines
