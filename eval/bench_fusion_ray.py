"""Fleet-scale fusion: link areas per second on the serial engine and on Ray, at 10^3 and 10^4 areas.

    python eval/bench_fusion_ray.py                         # 1,000 and 10,000 areas, serial and ray (2 CPUs)
    python eval/bench_fusion_ray.py --sizes 100 --num-cpus 2    # a smoke run
    python eval/bench_fusion_ray.py --ray-address auto      # the ray rows on a running Ray cluster

Data: simulated link areas. The real lane geometry of the 30 m link areas of the Karlsruhe
Lanelet2 fixture (``fixtures/real_maps/lanelet2_karlsruhe/mapping_example.osm``; the first
``--tiles`` of them), area ``k`` taking tile ``k mod tiles``; each area's prior is modified
(shift / delete / add) and its crowdsourced local maps simulated (``cleanmap_train.fusion.simulator``,
default settings, ``--maps-per-area`` traversals of ``--images-per-map`` images) from
the stream ``(seed, "fusion_link_area", k)`` of ``cleanmap_train.streams`` (as the protocol's), then fused with one policy (select, ICP, DBSCAN fusion,
update, AME against the tile's lanes). One task is that whole unit, simulation included, so that
the driver only sends ``(tile, k)`` and no engine waits on a serial simulation; it returns the
area's AME and selected maps (not the whole fusion result), which are compared between engines.

Both engines run ``cleanmap_train.fusion.engine.run_areas``, the function ``cleanmap fusion run``
and ``reproduce`` use. The ray rows run on one Ray session (started once; its start-up time is
reported apart and not in the rows). Linear cost: the time per area at 10^4 over the time per
area at 10^3, per engine (1.0 = linear). Prints a table and writes
``eval/results/bench_fusion_ray.json``. Timings are of this machine (shared; its load average is
recorded), not the paper's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from cleanmap_train.fusion import LinkArea, ReproduceConfig, fuse_link_area, parse_policy
from cleanmap_train.fusion.changes import modify_prior
from cleanmap_train.fusion.engine import run_areas
from cleanmap_train.fusion.reproduce import find_map_link_areas
from cleanmap_train.fusion.simulator import simulate_local_maps
from cleanmap_train.fusion.tiling import Tile
from cleanmap_train.ray_cluster import ray_session
from cleanmap_train.streams import stream

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "fixtures" / "real_maps" / "lanelet2_karlsruhe" / "mapping_example.osm"
#: 30 m squares with at least 3 lines within 20 deg of each other: small areas of real geometry.
AREA_RULE = {"tile_length": 30.0, "min_lines": 3, "max_angle_deg": 20.0}


@dataclass(frozen=True)
class SimulatedArea:
    """What a task gets: the tile and the area's index (its random stream)."""

    tile: Tile
    k: int

    @property
    def id(self) -> str:
        return f"{self.tile.id}#{self.k}"


def simulate_and_fuse(spec: SimulatedArea, *, seed: int, maps_per_area: int, images_per_map: int,
                      policy: str, config: ReproduceConfig) -> dict:
    """One simulated link area, fused: its AME (m) and selected local maps."""
    rng = stream(seed, "fusion_link_area", spec.k)
    tile = spec.tile
    prior, expected = modify_prior(tile.lanes, rng, config.changes)
    sims = simulate_local_maps(tile.lanes, tile.id, maps_per_area, rng, images_per_map=images_per_map,
                               config=config.simulator)
    area = LinkArea(tile.id, prior, [s.local_map for s in sims], tile.lanes, tile.bounds, expected)
    r = fuse_link_area(area, parse_policy(policy), config.fusion)
    return {"ame": (r.metrics or {}).get("ame"), "selected": r.selected}


def timed_run(fn, specs, engine: str, **kw) -> tuple[float, list]:
    t0 = time.perf_counter()
    out = run_areas(fn, specs, engine=engine, **kw)
    return time.perf_counter() - t0, out


def load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000], help="numbers of link areas")
    ap.add_argument("--engines", nargs="+", default=["serial", "ray"], choices=["serial", "ray"])
    ap.add_argument("--num-cpus", type=int, default=2, help="CPUs of the local Ray (default 2)")
    ap.add_argument("--ray-address", help="run the ray rows on this cluster (auto, HOST:6379, ray://HOST:10001)")
    ap.add_argument("--tiles", type=int, default=6, help="real link areas the simulated ones cycle through")
    ap.add_argument("--maps-per-area", type=int, default=3)
    ap.add_argument("--images-per-map", type=int, default=3)
    ap.add_argument("--policy", default="seq1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "eval" / "results" / "bench_fusion_ray.json")
    args = ap.parse_args(argv)
    config = ReproduceConfig(**AREA_RULE)
    lmap, search = find_map_link_areas(MAP, args.tiles, config)
    tiles = search.tiles
    fn = partial(simulate_and_fuse, seed=args.seed, maps_per_area=args.maps_per_area,
                 images_per_map=args.images_per_map, policy=args.policy, config=config)
    data = (f"simulated link areas: {len(tiles)} real {search.tile_length:g} m link areas of {lmap.name} "
            f"({sum(len(t.lanes) for t in tiles)} lane lines) cycled, each area with its prior modified and "
            f"{args.maps_per_area} simulated local maps of {args.images_per_map} images "
            f"(seed {args.seed}, area k: the stream (seed, 'fusion_link_area', k) of cleanmap_train.streams); policy {args.policy}")
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    print(f"data: {data}\nmachine: {machine}, load average {load():.2f}", flush=True)
    rows, answers = [], {}

    def record(n, engine, cpus, seconds, out, load0):
        failed = sum(not o.ok for o in out)
        row = {"areas": n, "engine": engine, "cpus": cpus, "seconds": round(seconds, 2),
               "areas_per_s": round(n / seconds, 2), "areas_per_s_per_core": round(n / seconds / cpus, 2),
               "s_per_area": round(seconds / n, 5), "failed": failed,
               "load_average": [round(load0, 2), round(load(), 2)]}
        rows.append(row)
        answers[(n, engine)] = [o.result for o in out]
        print(f"{n:>7,d} areas  {engine:<6s} {cpus:>3d} CPU  {seconds:9.2f} s  {n / seconds:8.2f} areas/s  "
              f"{n / seconds / cpus:7.2f} areas/s/core  ({failed} failed, load {load0:.2f} -> {load():.2f})",
              flush=True)

    sizes = sorted(args.sizes)
    startup = None
    if "serial" in args.engines:
        for n in sizes:
            specs = [SimulatedArea(tiles[k % len(tiles)], k) for k in range(n)]
            l0 = load()
            seconds, out = timed_run(fn, specs, "serial")
            record(n, "serial", 1, seconds, out, l0)
    if "ray" in args.engines:
        t0 = time.perf_counter()
        with ray_session(args.ray_address, None if args.ray_address else args.num_cpus) as ray:
            run_areas(fn, [SimulatedArea(tiles[0], 0)], engine="ray")  # workers up, modules imported
            startup = time.perf_counter() - t0
            cpus = int(ray.cluster_resources().get("CPU", 1))
            print(f"ray: {cpus} CPUs, start-up and first task {startup:.1f} s", flush=True)
            for n in sizes:
                specs = [SimulatedArea(tiles[k % len(tiles)], k) for k in range(n)]
                l0 = load()
                seconds, out = timed_run(fn, specs, "ray")
                record(n, "ray", cpus, seconds, out, l0)
    linear = {}
    for engine in args.engines:
        mine = {r["areas"]: r for r in rows if r["engine"] == engine}
        if len(mine) >= 2:
            lo, hi = min(mine), max(mine)
            linear[engine] = {"areas": [lo, hi], "s_per_area": [mine[lo]["s_per_area"], mine[hi]["s_per_area"]],
                              "ratio": round((mine[hi]["seconds"] / hi) / (mine[lo]["seconds"] / lo), 3)}
            print(f"{engine}: time per area {mine[lo]['s_per_area'] * 1e3:.2f} ms at {lo:,d} areas, "
                  f"{mine[hi]['s_per_area'] * 1e3:.2f} ms at {hi:,d}: ratio {linear[engine]['ratio']:.3f} "
                  f"(1 = linear cost)")
    same = {n: answers[(n, "serial")] == answers[(n, "ray")] for n in sizes
            if (n, "serial") in answers and (n, "ray") in answers}
    if same:
        print("ray gives the serial AME and selections: " + ", ".join(f"{n:,d} areas {v}" for n, v in same.items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "benchmark": "fusion engines: serial and ray, link areas per second",
        "data": data, "map": str(MAP.relative_to(ROOT)), "machine": machine,
        "policy": args.policy, "maps_per_area": args.maps_per_area, "images_per_map": args.images_per_map,
        "ray_address": args.ray_address or f"local ray.init(num_cpus={args.num_cpus})",
        "ray_startup_s": None if startup is None else round(startup, 2),
        "rows": rows, "linear": linear, "ray_equals_serial": {str(n): v for n, v in same.items()},
    }, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
