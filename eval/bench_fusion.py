"""Fusion benchmark: ICP and DBSCAN fusion time as link areas get denser and more numerous.

    python eval/bench_fusion.py                 # full sizes: 1e3..1e6 points, 1..1000 link areas
    python eval/bench_fusion.py --quick         # smaller sizes (a smoke run)

Workload: the first multi-lane link area tiled from the Karlsruhe Lanelet2 fixture (real lane
geometry), its prior modified as in ``cleanmap fusion reproduce``, and 5 local maps made by
sampling its lanes with 10 cm lateral noise and a rigid pose error (1 m, 0.3 deg), so that a
link area holds the requested number of points. Timed:

1. points per link area ``N`` (all 5 maps together): ICP of every map onto the prior (with the
   default subsample of 1,000 points per map, and on all points), DBSCAN fusion of the aligned
   points plus the prior's, and the whole ``fuse_link_area`` (select, align, fuse, update);
2. link areas ``1 .. 1000`` of 10,000 points each, fused on the fusion engine
   (``cleanmap_train.fusion.engine.run_areas``, as ``cleanmap fusion run``): Ray tasks on a local
   Ray of ``--workers`` CPUs (``--engine serial``: one after another in this process).
   ``eval/bench_fusion_ray.py`` compares the engines at 10^3 and 10^4 small link areas.

The growth exponent is the slope of log(time) against log(size). Also checks the target:
a link area with 5 local maps of 10,000 points each fuses in under 1 second. Prints a table and
writes ``eval/results/bench_fusion.json``. Timings are of this machine, not the paper's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from cleanmap_train.fusion import (
    POLICIES,
    FusionConfig,
    ICPConfig,
    LinkArea,
    LocalMap,
    fuse_link_area,
    fuse_points,
    icp,
    lane_target,
)
from cleanmap_train.fusion.dbscan_fusion import PRIOR_SOURCE
from cleanmap_train.fusion.engine import run_areas
from cleanmap_train.fusion.geometry import resample_polyline
from cleanmap_train.fusion.icp import apply_transform, rigid_transform
from cleanmap_train.fusion.maps import lane_points
from cleanmap_train.ray_cluster import ray_session

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "fixtures" / "real_maps" / "lanelet2_karlsruhe" / "mapping_example.osm"
N_MAPS = 5


def base_area():
    from cleanmap_train.fusion.reproduce import build_link_areas

    area, _ = build_link_areas(MAP, seed=0, n_link_areas=1, maps_per_area=1, images_per_map=1)[0]
    return area.prior, area.ground_truth


def make_area(prior, gt, n_points: int, seed: int) -> LinkArea:
    """5 local maps with ``n_points`` points in all, sampled from ``gt`` with noise and pose error.

    The link area carries no ground truth, so ``fuse_link_area`` times fusion, not evaluation."""
    rng = np.random.default_rng(seed)
    total = sum(lane.length for lane in gt)
    spacing = total * N_MAPS / n_points
    c = np.concatenate([lane.points for lane in gt]).mean(axis=0)
    maps = []
    for k in range(N_MAPS):
        p = np.concatenate([resample_polyline(lane.points, spacing, phase=rng.uniform(0, spacing)) for lane in gt])
        p = p + rng.normal(0, 0.1, p.shape)
        pose = rigid_transform(0, c + rng.normal(0, 1.0, 2)) @ rigid_transform(np.radians(rng.normal(0, 0.3)), [0, 0]) \
            @ rigid_transform(0, -c)
        p = apply_transform(pose, p)
        idx = np.minimum((np.arange(len(p)) * 10) // max(len(p), 1), 9)
        maps.append(LocalMap(f"m{k}", "A", p, idx, np.full(10, 9.0 - k)))
    return LinkArea("A", prior, maps)


def timed(fn, repeat: int = 1) -> float:
    """Best wall time of ``repeat`` runs (s)."""
    return timed_cpu(fn, repeat)[0]


def timed_cpu(fn, repeat: int = 1) -> tuple[float, float]:
    """Best wall time and best CPU time of this process over ``repeat`` runs (s). On a shared
    machine the CPU time is the better estimate of the uncontended wall time (the work is
    single-threaded)."""
    wall, cpu = float("inf"), float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return wall, cpu


def bench_points(prior, gt, sizes, repeat):
    target, normals = lane_target(prior, 0.25)
    full = ICPConfig(max_points=10**9)
    rows = []
    for n in sizes:
        area = make_area(prior, gt, n, seed=n)
        n_real = sum(len(m.points) for m in area.local_maps)
        t_icp = timed(lambda a=area: [icp(m.points, target, normals) for m in a.local_maps], repeat)
        t_icp_all = timed(lambda a=area: [icp(m.points, target, normals, config=full) for m in a.local_maps], repeat)
        aligned = [icp(m.points, target, normals).apply(m.points) for m in area.local_maps]
        ppts, _ = lane_points(prior, 0.5)
        pts = np.concatenate(aligned + [ppts])
        src = np.concatenate([np.full(len(a), i) for i, a in enumerate(aligned)] + [np.full(len(ppts), PRIOR_SOURCE)])
        t_dbscan = timed(lambda p=pts, s=src: fuse_points(p, s), repeat)
        t_total, c_total = timed_cpu(lambda a=area: fuse_link_area(a, POLICIES["baseline"], FusionConfig()), repeat)
        rows.append({"points": n_real, "icp_s": t_icp, "icp_all_points_s": t_icp_all, "dbscan_fusion_s": t_dbscan,
                     "fuse_link_area_s": t_total, "fuse_link_area_cpu_s": c_total})
        print(f"{n_real:>9,d} pts  ICP {t_icp:8.3f} s  ICP(all) {t_icp_all:8.3f} s  DBSCAN {t_dbscan:8.3f} s  "
              f"fuse_link_area {t_total:8.3f} s (CPU {c_total:.3f} s)", flush=True)
    return rows


def _one_area(args):
    prior, gt, n_points, seed = args
    area = make_area(prior, gt, n_points, seed)
    t0 = time.perf_counter()
    fuse_link_area(area, POLICIES["baseline"], FusionConfig())
    return time.perf_counter() - t0


def bench_areas(prior, gt, counts, n_points, workers, engine="ray"):
    rows = []
    kw = {"engine": engine}  # the ray rows run on the session opened below
    with ray_session(num_cpus=workers) if engine == "ray" else nullcontext():
        run_areas(_one_area, [(prior, gt, 1000, 0)] * workers, ids=["warm"] * workers, **kw)  # workers up
        for n in counts:
            t0 = time.perf_counter()
            out = run_areas(_one_area, [(prior, gt, n_points, s) for s in range(n)], ids=[str(s) for s in range(n)], **kw)
            wall = time.perf_counter() - t0
            failed = [o.failure_json() for o in out if not o.ok]
            if failed:
                raise RuntimeError(f"{len(failed)} link areas failed, first: {failed[0]}")
            per = [o.result for o in out]
            rows.append({"link_areas": n, "wall_s": wall, "mean_area_s": float(np.mean(per)),
                         "areas_per_s": n / wall})
            print(f"{n:>5d} link areas x {n_points:,d} pts  wall {wall:8.2f} s  "
                  f"mean per area {np.mean(per):.3f} s  {n / wall:7.1f} areas/s ({engine}, {workers} CPUs)", flush=True)
    return rows


def exponent(x, y) -> float:
    """Slope of log(y) against log(x)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sizes 1e3..1e5 points and 1..100 link areas")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="CPUs of the local Ray")
    ap.add_argument("--engine", choices=("ray", "serial"), default="ray", help="engine of the link-area rows")
    ap.add_argument("--repeat", type=int, default=1, help="best of this many runs per size")
    ap.add_argument("--out", type=Path, default=ROOT / "eval" / "results" / "bench_fusion.json")
    args = ap.parse_args(argv)
    sizes = [1_000, 10_000, 100_000] if args.quick else [1_000, 10_000, 100_000, 1_000_000]
    counts = [1, 10, 100] if args.quick else [1, 10, 100, 1000]
    prior, gt = base_area()
    print(f"workload: Karlsruhe Lanelet2 link area, {len(gt)} lane lines, {sum(lane.length for lane in gt):.0f} m; "
          f"{N_MAPS} local maps per area; machine: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores")
    print("== points per link area")
    pts_rows = bench_points(prior, gt, sizes, args.repeat)
    x = [r["points"] for r in pts_rows]
    exps = {k: exponent(x, [r[k] for r in pts_rows]) for k in ("icp_s", "icp_all_points_s", "dbscan_fusion_s",
                                                               "fuse_link_area_s", "fuse_link_area_cpu_s")}
    print("growth exponents (time ~ points^k): " + ", ".join(f"{k} {v:.2f}" for k, v in exps.items()))
    target = make_area(prior, gt, 50_000, seed=7)
    t_target, c_target = timed_cpu(lambda: fuse_link_area(target, POLICIES["baseline"], FusionConfig()), 5)
    ok = t_target < 1.0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"target: 5 local maps x 10,000 points fuse in {t_target:.3f} s wall, {c_target:.3f} s CPU (best of 5, "
          f"load average {load:.1f} on {os.cpu_count()} cores): {'PASS' if ok else 'FAIL'} (< 1 s wall)")
    print(f"== link areas ({args.engine}, {args.workers} CPUs)")
    area_rows = bench_areas(prior, gt, counts, 10_000, args.workers, args.engine)
    exp_areas = exponent([r["link_areas"] for r in area_rows], [r["wall_s"] for r in area_rows])
    print(f"growth exponent (wall ~ link_areas^k): {exp_areas:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "workload": "Karlsruhe Lanelet2 link area (real geometry), 5 local maps with 0.1 m noise and 1 m / 0.3 deg pose error",
        "machine": {"cores": os.cpu_count(), "processor": platform.processor() or platform.machine()},
        "points": pts_rows, "points_exponents": exps,
        "target_5x10000_fuse_s": t_target, "target_5x10000_fuse_cpu_s": c_target, "target_met": ok,
        "load_average_at_target": load,
        "link_areas": area_rows, "link_areas_exponent": exp_areas, "workers": args.workers, "engine": args.engine,
    }, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
