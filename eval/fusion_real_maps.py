"""Fusion on real Lanelet2 maps: the AME table per map over seeds, and the Lanelet2 round trip.

    python eval/fusion_real_maps.py                       # the maps under fixtures/real_maps, 10 seeds
    python eval/fusion_real_maps.py --maps DIR_OR_OSM ... --seeds 10 --out eval/results/fusion_real_maps

For every ``.osm`` file given (a folder is searched recursively):

1. **round trip** (CleanMAP's map update writes the prior back): read with ``lanelet2``
   (:func:`cleanmap_train.fusion.read_lanelet2`), write with
   :func:`cleanmap_train.fusion.write_lanelet2` (no change), read again; reports the largest
   lane-line vertex difference (m), whether the node / way / relation ids are the same, and what
   the writer put back that the library dropped;
2. **the AME table**: :func:`cleanmap_train.fusion.reproduce` with default settings, ``--seeds``
   seeds: per policy the mean AME with its 95 % bootstrap interval over seeds x link areas,
   coverage and F1 beside it.

Prints both tables (markdown) and writes ``OUT/summary.json``, ``OUT/summary.md`` and each map's
``OUT/<map>/table.md``. The local maps are simulated (data_cards/crowdsourcing_simulator.md); the
maps are real and each is named by its file and place.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from cleanmap_train.fusion import (
    LANE_MARKING_TYPES,
    ROAD_EDGE_TYPES,
    MapError,
    read_lanelet2,
    reproduce,
    write_lanelet2,
)
from cleanmap_train.fusion.statistics import format_interval
from cleanmap_train.ray_cluster import ENGINES

ROOT = Path(__file__).resolve().parents[1]
LINES = LANE_MARKING_TYPES + ROAD_EDGE_TYPES


def osm_files(paths: list[Path]) -> list[tuple[str, Path]]:
    """``(key, file)`` per map: the key is the first folder below a searched folder (the data set's
    name), else the file's stem."""
    out = []
    for p in paths:
        if p.is_dir():
            for f in sorted(p.rglob("*.osm")):
                rel = f.relative_to(p).parts
                out.append((rel[0] if len(rel) > 1 else f.stem, f))
        elif p.is_file():
            out.append((p.stem, p))
        else:
            raise SystemExit(f"{p}: no such file or folder")
    return out


def _ids(path: Path) -> dict[str, set[str]]:
    root = ET.parse(path).getroot()
    return {k: {e.get("id") for e in root.iter(k) if e.get("action") != "delete"} for k in ("node", "way", "relation")}


def round_trip(path: Path) -> dict:
    """Read -> write -> read of one map (no change): geometry difference and ids."""
    t0 = time.perf_counter()
    a = read_lanelet2(path, line_types=LINES)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "round_trip.osm"
        rep = write_lanelet2(out, a)
        b = read_lanelet2(out, line_types=LINES, origin=(a.frame.lat0, a.frame.lon0))
        ids_a, ids_b = _ids(path), _ids(out)
    la, lb = {lane.id: lane for lane in a.lanes}, {lane.id: lane for lane in b.lanes}
    diff = max(float(np.abs(la[k].points - lb[k].points).max()) for k in la) if set(la) == set(lb) else None
    return {"map": a.name, "lane_lines": len(a.lanes), "lane_ids_same": set(la) == set(lb),
            "max_vertex_difference_m": diff, "element_ids_same": ids_a == ids_b,
            "elements": {k: len(v) for k, v in ids_a.items()}, "library_load_errors": len(a.load_errors),
            "restored_elements": rep.restored_elements, "restored_members": rep.restored_members,
            "restored_tags": rep.restored_tags, "seconds": round(time.perf_counter() - t0, 2)}


def _label(t: dict) -> str:
    """The map's file and its place (the origin of its frame)."""
    lat, lon = t["frame"]["origin"]
    return f"{t['map_file']} ({lat:.3f}, {lon:.3f})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=Path, nargs="+", default=[ROOT / "fixtures" / "real_maps"],
                    help=".osm files or folders to search (default: fixtures/real_maps)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--link-areas", type=int, default=6)
    ap.add_argument("--engine", choices=ENGINES, default="serial",
                    help="where the link areas are fused: serial, or ray (cleanmap_train[ray])")
    ap.add_argument("--ray-address", default=None, help="a Ray cluster (default: a local Ray)")
    ap.add_argument("--out", type=Path, default=ROOT / "eval" / "results" / "fusion_real_maps")
    args = ap.parse_args(argv)
    maps = osm_files(args.maps)
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"seeds": args.seeds, "link_areas": args.link_areas, "maps": {}}
    trips, tables = [], []
    for key, path in maps:
        print(f"== {path}", flush=True)
        rt = round_trip(path)
        trips.append((key, rt))
        t0 = time.perf_counter()
        try:
            t = reproduce(path, args.out / key, seeds=args.seeds, n_link_areas=args.link_areas, engine=args.engine,
                          address=args.ray_address, plots=True)
        except MapError as e:
            summary["maps"][key] = {"round_trip": rt, "error": str(e)}
            print(f"   no table: {e}")
            continue
        summary["maps"][key] = {"round_trip": rt, "data": t["data"], "tile_length_m": t["tile_length_m"],
                                "n_link_areas": t["n_link_areas"], "summary": t["summary"],
                                "seconds": round(time.perf_counter() - t0, 1)}
        tables.append((key, t))
        print(f"   {t['n_link_areas']} link areas of {t['tile_length_m']:g} m, {time.perf_counter() - t0:.0f} s", flush=True)
    lines = ["## Lanelet2 round trip (read -> write -> read, no change)", "",
             "| map | lane lines | same lane ids | max vertex difference (m) | same node/way/relation ids | "
             "elements the library skipped, put back | members / tags put back |", "|---|---|---|---|---|---|---|"]
    for _key, rt in trips:
        d = rt["max_vertex_difference_m"]
        lines.append(f"| {rt['map']} | {rt['lane_lines']} | {rt['lane_ids_same']} | "
                     f"{'-' if d is None else f'{d:.1e}'} | {rt['element_ids_same']} | {rt['restored_elements']} | "
                     f"{rt['restored_members']} / {rt['restored_tags']} |")
    if tables:
        pols = tables[0][1]["policies"]
        lines += ["", f"## Mean AME (m) [95% bootstrap interval over {args.seeds} seeds x link areas]", "",
                  "| map | link areas | " + " | ".join(pols) + " |", "|---|---|" + "---|" * len(pols)]
        for _key, t in tables:
            lines.append(f"| {_label(t)} | {t['n_link_areas']} x {t['tile_length_m']:g} m | "
                         + " | ".join(format_interval(t["summary"][p]["ame"]) for p in pols) + " |")
        for metric, title in (("coverage", "Coverage (share of true lane length within 0.5 m of the fused map)"),
                              ("f1", "F1 of lane length within 0.5 m (precision and coverage)")):
            lines += ["", f"## {title} [95% interval]", "", "| map | " + " | ".join(pols) + " |",
                      "|---|" + "---|" * len(pols)]
            for _key, t in tables:
                lines.append(f"| {_label(t)} | "
                             + " | ".join(format_interval(t["summary"][p][metric], 2) for p in pols) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    (args.out / "summary.md").write_text(text)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {args.out}/summary.md, summary.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
