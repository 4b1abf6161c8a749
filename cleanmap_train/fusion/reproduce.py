"""The paper's fusion protocol on real Lanelet2 geometry (SPEC section 8, its AME table).

``reproduce(map_path, out_dir)``: read the map's lane lines, cut them into link areas, keep the
multi-lane road segments, make a modified prior per link area (shift / delete / add), simulate
crowdsourced local maps (``simulator``; per-image confidences from a :class:`ConfidenceSource`),
run every selection policy through ICP + DBSCAN fusion + update, and write

- ``table.json``: one row per link area with AME (and coverage, Chamfer, updated-map AME, change
  precision / recall) per policy, their means, the paper's numbers, what data it ran on;
- ``table.md``: the same beside the paper's table, labelled as the paper's;
- ``ame.png``: grouped bars like the paper's figure; ``link_area.png``: one link area;
- ``config.yaml``: the resolved configuration.

The paper's link areas and data are not ours: our rows are link areas tiled from the Karlsruhe
Lanelet2 map with simulated local maps.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import save_yaml, to_dict
from ..paper_reference import FUSION_AME, FUSION_AME_MEAN, FUSION_MAP_CONFIDENCES, MAX_PERMITTED_LANE_ERROR_M
from .changes import ChangeConfig, modify_prior
from .io_lanelet2 import LANE_MARKING_TYPES, ROAD_EDGE_TYPES, read_lanelet2
from .maps import LinkArea, MapError
from .pipeline import FusionConfig, LinkAreaResult, fuse_link_area, json_safe
from .selection import parse_policy
from .simulator import ConfidenceSource, SimulatedMap, SimulatorConfig, simulate_local_maps
from .tiling import pick_link_areas, tile_lanes

#: The columns of the table: the paper's five rows plus the band rule.
TABLE_POLICIES = ("baseline", "seq1", "seq3", "seq5", "band", "threshold")
METRICS = ("ame", "coverage", "chamfer", "ame_updated", "change_precision", "change_recall")


@dataclass(frozen=True)
class ReproduceConfig:
    """Everything the protocol uses besides seed and sizes (see the data card for the choices)."""

    tile_length: float = 50.0  # m, side of a link-area square
    line_types: tuple[str, ...] = LANE_MARKING_TYPES + ROAD_EDGE_TYPES
    min_lines: int = 4  # lines longer than half the tile side
    min_parallel_share: float = 0.8
    min_line_gap: float = 2.0  # m, no two lines closer (they would fuse into one cluster)
    policies: tuple[str, ...] = TABLE_POLICIES
    plot_policy: str = "seq3"
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig)
    changes: ChangeConfig = field(default_factory=ChangeConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)


def build_link_areas(map_path, *, seed: int = 0, n_link_areas: int = 6, maps_per_area: int = 5,
                     images_per_map: int = 10, config: ReproduceConfig = ReproduceConfig(),
                     confidence_source: ConfidenceSource | None = None) -> list[tuple[LinkArea, list[SimulatedMap]]]:
    """Tile the map, pick the link areas, modify their priors and simulate their local maps.

    Each link area ``k`` draws from ``numpy.random.default_rng([seed, k])``, so areas do not
    depend on each other. Raises ``MapError`` when the map has no qualifying link area.
    """
    lmap = read_lanelet2(map_path, line_types=config.line_types)
    tiles = tile_lanes(lmap.lanes, config.tile_length)
    picked = pick_link_areas(tiles, n_link_areas, min_lines=config.min_lines,
                             min_parallel_share=config.min_parallel_share, min_gap=config.min_line_gap)
    if not picked:
        raise MapError(f"{map_path}: no {config.tile_length:g} m tile holds {config.min_lines} separate parallel "
                       f"lane lines of types {', '.join(config.line_types)}")
    out = []
    for k, tile in enumerate(picked):
        rng = np.random.default_rng([seed, k])
        prior, expected = modify_prior(tile.lanes, rng, config.changes)
        sims = simulate_local_maps(tile.lanes, tile.id, maps_per_area, rng, images_per_map=images_per_map,
                                   config=config.simulator, confidence_source=confidence_source)
        area = LinkArea(tile.id, prior, [s.local_map for s in sims], tile.lanes, tile.bounds, expected)
        out.append((area, sims))
    return out


def run_policies(area: LinkArea, policies: tuple[str, ...], fusion: FusionConfig) -> dict[str, LinkAreaResult]:
    """Every policy on one link area (pure; runs in a worker process when parallel)."""
    return {name: fuse_link_area(area, parse_policy(name), fusion) for name in policies}


def _row(area: LinkArea, results: dict[str, LinkAreaResult]) -> dict:
    row = {"link_area": area.id, "bounds": [round(v, 2) for v in area.bounds], "n_lanes": len(area.ground_truth),
           "gt_length_m": round(sum(lane.length for lane in area.ground_truth), 1),
           "map_confidences": sorted((round(m.confidence, 3) for m in area.local_maps), reverse=True),
           "expected_changes": [c.to_json() for c in area.expected_changes]}
    for metric in METRICS:
        row[metric] = {}
    row["selected"] = {}
    for name, r in results.items():
        m, mu, ch = r.metrics or {}, r.metrics_updated or {}, r.changes or {}
        row["ame"][name] = m.get("ame")
        row["coverage"][name] = m.get("coverage")
        row["chamfer"][name] = m.get("chamfer")
        row["ame_updated"][name] = mu.get("ame")
        row["change_precision"][name] = ch.get("precision")
        row["change_recall"][name] = ch.get("recall")
        row["selected"][name] = r.selected
    return json_safe(row)


def _means(rows: list[dict], policies) -> dict:
    out = {}
    for metric in METRICS:
        out[metric] = {}
        for p in policies:
            vals = [r[metric][p] for r in rows if r[metric].get(p) is not None]
            out[metric][p] = float(np.mean(vals)) if vals else None
        out[f"{metric}_n"] = {p: sum(1 for r in rows if r[metric].get(p) is not None) for p in policies}
    return out


def _fmt(v, digits=3) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def _md_table(rows, mean, metric, policies, digits=3) -> list[str]:
    lines = ["| link area | " + " | ".join(policies) + " |", "|---|" + "---|" * len(policies)]
    for r in rows:
        lines.append(f"| {r['link_area']} | " + " | ".join(_fmt(r[metric].get(p), digits) for p in policies) + " |")
    lines.append("| **mean** | " + " | ".join(_fmt(mean[metric].get(p), digits) for p in policies) + " |")
    return lines


def _ranking(policies, values, tol: float = 1e-9) -> str:
    """``a < b = c`` from the smallest value up (equal values joined by ``=``)."""
    order = sorted(policies, key=lambda p: values[p])
    text = order[0]
    for prev, cur in zip(order[:-1], order[1:], strict=True):
        text += (" = " if abs(values[cur] - values[prev]) <= tol else " < ") + cur
    return text


def _shape_notes(table: dict) -> list[str]:
    """Plain statements comparing the shape of our mean AME with the paper's."""
    mean = table["mean"]["ame"]
    paper = FUSION_AME_MEAN
    common = [p for p in paper if mean.get(p) is not None]
    notes = [f"- mean AME ranking, best first: ours {_ranking(common, mean)}; "
             f"the paper's {_ranking(common, paper)}."]
    rows = table["rows"]
    for p in ("seq1", "seq3", "seq5", "threshold", "band"):
        pairs = [(r["ame"].get(p), r["ame"].get("baseline")) for r in rows]
        pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
        if pairs:
            wins = sum(1 for a, b in pairs if a < b)
            paper_wins = sum(1 for v in FUSION_AME.values() if v.get(p, math.inf) < v["baseline"]) if p in paper else None
            extra = f" (the paper: {paper_wins} of {len(FUSION_AME)})" if paper_wins is not None else ""
            notes.append(f"- {p} has a lower AME than baseline in {wins} of {len(pairs)} link areas{extra}.")
    if table["maps_per_area"] <= 5:
        notes.append(f"- with {table['maps_per_area']} local maps per link area seq5 selects every map, so it equals "
                     "baseline by construction (the paper's baseline fused more maps than its Seq5).")
    cov = table["mean"]["coverage"]
    if cov.get("seq1") is not None and cov.get("baseline") is not None:
        notes.append(f"- coverage (share of ground-truth length within 0.5 m of the fused map): seq1 "
                     f"{cov['seq1']:.2f}, seq3 {_fmt(cov.get('seq3'), 2)}, baseline {cov['baseline']:.2f}; "
                     "a lower AME with a lower coverage is a smaller, not a better, map.")
    return notes


def table_markdown(table: dict) -> str:
    """``table.md``: our tables, then the paper's, clearly labelled."""
    pols = table["policies"]
    mean = table["mean"]
    lines = ["# Map fusion AME: our reproduction beside the paper's", "",
             f"**Our data**: {table['data']}", "",
             f"Seed {table['seed']}, {table['n_link_areas']} link areas of {table['tile_length_m']:g} m, "
             f"{table['maps_per_area']} local maps per area, {table['images_per_map']} images per map, "
             f"confidences from `{table['confidence_source']}`. AME of the fused map (m), lateral "
             "point-to-polyline error against the Lanelet2 lane lines:", ""]
    lines += _md_table(table["rows"], mean, "ame", pols)
    lines += ["", "Coverage of the ground truth by the fused map (share of length within 0.5 m):", ""]
    lines += _md_table(table["rows"], mean, "coverage", pols, 2)
    lines += ["", "AME of the updated map (prior + detected shift / delete / add), m:", ""]
    lines += _md_table(table["rows"], mean, "ame_updated", pols)
    lines += ["", "Change recall (known modifications found) / precision (detected changes that are real):", ""]
    lines += ["| policy | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols),
              "| recall | " + " | ".join(_fmt(mean["change_recall"].get(p), 2) for p in pols) + " |",
              "| precision | " + " | ".join(_fmt(mean["change_precision"].get(p), 2) for p in pols) + " |"]
    lines += ["", "Local-map confidences per link area (ranked): " +
              "; ".join(f"{r['link_area']}: " + " ".join(f"{c:.2f}" for c in r["map_confidences"]) for r in table["rows"]),
              "", "## The paper's numbers (their link areas and data, not ours)", "",
              "From the CleanMAP paper (SPEC section 8): six link areas of a survey-mapped road in Daxing, "
              "Beijing, real crowdsourced local maps. Their `threshold` column is the MiniGPT row "
              "(images with zero-shot MiniGPT-v2 confidence >= 7). The paper has no `band` row.", ""]
    ppols = [p for p in pols if p in FUSION_AME_MEAN]
    lines += ["| paper link area | " + " | ".join(ppols) + " |", "|---|" + "---|" * len(ppols)]
    for area, vals in FUSION_AME.items():
        lines.append(f"| {area} | " + " | ".join(_fmt(vals[p], 2) for p in ppols) + " |")
    lines.append("| **mean** | " + " | ".join(_fmt(FUSION_AME_MEAN[p], 2) for p in ppols) + " |")
    lines += ["", "Paper's local-map confidences (ranked): " +
              "; ".join(f"{a}: " + " ".join(f"{c:.2f}" for c in v) for a, v in FUSION_MAP_CONFIDENCES.items()),
              f"The paper cites {MAX_PERMITTED_LANE_ERROR_M} m as the maximum permitted lane-line error.",
              "", "## Shape comparison (computed from the two tables)", ""]
    lines += _shape_notes(table)
    return "\n".join(lines) + "\n"


def reproduce(map_path, out_dir, *, seed: int = 0, n_link_areas: int = 6, maps_per_area: int = 5,
              confidence_source: ConfidenceSource | None = None, images_per_map: int = 10, workers: int = 1,
              config: ReproduceConfig | None = None, plots: bool = True) -> dict:
    """Run the protocol and write the outputs under ``out_dir``; returns the table (as JSON data).

    ``confidence_source`` gives the per-image confidences (default: ``SimulatedConfidence``);
    ``workers > 1`` fuses link areas in parallel processes (confidences are drawn first, in this
    process, so a model-backed source is never copied to workers).
    """
    config = config or ReproduceConfig()
    for p in config.policies:
        parse_policy(p)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    built = build_link_areas(map_path, seed=seed, n_link_areas=n_link_areas, maps_per_area=maps_per_area,
                             images_per_map=images_per_map, config=config, confidence_source=confidence_source)
    areas = [a for a, _ in built]
    if workers > 1 and len(areas) > 1:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
            results = list(ex.map(run_policies, areas, [config.policies] * len(areas), [config.fusion] * len(areas)))
    else:
        results = [run_policies(a, config.policies, config.fusion) for a in areas]
    rows = [_row(a, r) for a, r in zip(areas, results, strict=True)]
    source_name = type(confidence_source).__name__ if confidence_source is not None else "SimulatedConfidence"
    table = {
        "data": (f"{len(areas)} link areas tiled from the Karlsruhe Lanelet2 map {Path(map_path).name} (real lane "
                 f"geometry, line types {', '.join(config.line_types)}) with simulated crowdsourced local maps "
                 "(data_cards/crowdsourcing_simulator.md); not the paper's data"),
        "map": str(map_path), "seed": seed, "n_link_areas": len(areas), "tile_length_m": config.tile_length,
        "maps_per_area": maps_per_area, "images_per_map": images_per_map, "confidence_source": source_name,
        "policies": list(config.policies),
        "policy_rules": {p: parse_policy(p).describe() for p in config.policies},
        "rows": rows,
        "mean": _means(rows, config.policies),
        "paper": {"per_area": {str(k): dict(v) for k, v in FUSION_AME.items()}, "mean": dict(FUSION_AME_MEAN),
                  "map_confidences": {str(k): list(v) for k, v in FUSION_MAP_CONFIDENCES.items()},
                  "note": "the paper's link areas and data (Daxing, Beijing); threshold = MiniGPT >= 7"},
        "link_area_details": {a.id: {p: r.to_json() for p, r in res.items()} for a, res in zip(areas, results, strict=True)},
    }
    table = json_safe(table)
    (out_dir / "table.json").write_text(json.dumps(table, indent=1))
    (out_dir / "table.md").write_text(table_markdown(table))
    save_yaml({"seed": seed, "n_link_areas": n_link_areas, "maps_per_area": maps_per_area,
               "images_per_map": images_per_map, "confidence_source": source_name, **to_dict(config)},
              out_dir / "config.yaml")
    if plots:
        from .plots import plot_ame_bars, plot_link_area

        plot_ame_bars(table, out_dir / "ame.png", paper=table["paper"])
        pol = config.plot_policy if config.plot_policy in results[0] else config.policies[0]
        plot_link_area(areas[0], results[0][pol], out_dir / "link_area.png")
    return table
