"""Fleet-scale scoring: images/s of ``cleanmap score`` in one process, ``--processes 2`` and ``--engine ray``.

    python eval/bench_score_ray.py                                   # runs/demo's model and ONNX student, 2,000 images
    python eval/bench_score_ray.py --images 200 --models runs/demo/model   # a smoke run
    python eval/bench_score_ray.py --ray-address auto                # the ray rows on a running Ray cluster

Data: the first ``--images`` images of the demo's synthetic training set (``runs/demo/data/train``,
a ``save_to_disk`` dataset), written once as JPEG files (quality 90) into a temporary folder, the
fleet's case: a folder of uploads, each image decoded by whoever scores it.

Each model directory (default: the demo's exported MLLM ``runs/demo/model`` and its ONNX student
``runs/demo/deploy/onnx``) scores that folder three times, side by side, each run the whole command
in a fresh process into a fresh output: ``cleanmap score`` (one process, one torch thread),
``cleanmap score --processes 2`` and ``cleanmap score --engine ray --actors 2`` (one torch thread
per process or actor; the ONNX student runs onnxruntime's default threads in each). The ray rows
join one local Ray of ``--num-cpus`` CPUs started here first (``--address``, as a fleet's driver
joins its running cluster); that Ray's start-up is reported apart and is not in the rows. Every
row's seconds are the command's wall clock: imports, the model's loading (per process or actor),
scoring and the merged output. Each run's rows are compared with the one-process run's (the largest
difference of any probability, C_L, GCS or DPCS, and whether every id is there once).

Prints a table and writes ``eval/results/bench_score_ray.json``. Timings are of this machine (its
load average before and after each row is recorded: on a shared machine they are upper bounds), not
the paper's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "runs" / "demo"


def load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def write_images(dataset: Path, n: int, folder: Path) -> int:
    """The first ``n`` images of a saved dataset as ``ID.jpg`` files in ``folder`` (a ``/`` in an id as
    ``__``); how many."""
    import datasets

    ds = datasets.load_from_disk(str(dataset))
    ds = ds.select(range(min(n, len(ds)))).select_columns(["id", "image"])
    folder.mkdir(parents=True)
    for row in ds:
        name = str(row["id"]).replace("/", "__")  # the real copies' ids are paths
        row["image"].convert("RGB").save(folder / f"{name}.jpg", quality=90)
    return len(ds)


def by_id(path: Path) -> dict[str, dict]:
    from cleanmap_train.scoring.writer import read_rows

    rows = read_rows(path)
    out = {r["id"]: r for r in rows}
    if len(out) != len(rows):
        raise AssertionError(f"{path}: an id is written twice")
    return out


def max_difference(a: dict[str, dict], b: dict[str, dict]) -> float:
    """The largest |difference| of any probability, C_L, GCS or DPCS between two runs' rows (inf
    when their ids or factor scores differ)."""
    if a.keys() != b.keys():
        return float("inf")
    worst = 0.0
    for k, ra in a.items():
        rb = b[k]
        if "error" in ra or "error" in rb:
            if ra != rb:
                return float("inf")
            continue
        if ra["factors"] != rb["factors"]:
            return float("inf")
        worst = max(worst, *(abs(ra[c] - rb[c]) for c in ("c_l", "gcs", "dpcs")))
        for f, d in ra["distributions"].items():
            worst = max(worst, *(abs(x - y) for x, y in zip(d, rb["distributions"][f], strict=True)))
    return worst


def run_command(args: list[str], out: Path) -> float:
    """Wall seconds of ``cleanmap score ARGS --out OUT`` in a fresh process (its output checked)."""
    cmd = [sys.executable, "-m", "cleanmap_train", "score", *args, "--out", str(out), "--no-progress"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return seconds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, nargs="+", default=[DEMO / "model", DEMO / "deploy" / "onnx"],
                    help="model directories (default: the demo's MLLM and ONNX student)")
    ap.add_argument("--data", type=Path, default=DEMO / "data" / "train", help="a save_to_disk dataset of images")
    ap.add_argument("--images", type=int, default=2000)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--actors", type=int, default=2)
    ap.add_argument("--num-cpus", type=int, default=2, help="CPUs of the local Ray (default 2)")
    ap.add_argument("--ray-address", help="run the ray rows on this cluster (auto, HOST:6379)")
    ap.add_argument("--out", type=Path, default=ROOT / "eval" / "results" / "bench_score_ray.json")
    args = ap.parse_args(argv)
    for d in args.models:
        if not (d / "config.json").is_file():
            raise SystemExit(f"{d}: no model directory (run `make demo`, or give --models)")
    import ray

    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-score-ray-") as tmp:
        tmp = Path(tmp)
        n = write_images(args.data, args.images, tmp / "images")
        data = f"the first {n} images of {args.data} as JPEG files (quality 90)"
        print(f"data: {data}\nmachine: {machine}, load average {load():.2f}", flush=True)
        t0 = time.perf_counter()
        if args.ray_address:
            ray.init(address=args.ray_address)
        else:
            ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
        address = ray.get_runtime_context().gcs_address
        startup = time.perf_counter() - t0
        cpus = int(ray.cluster_resources().get("CPU", 0))
        print(f"ray: {cpus} CPUs at {address}, start-up {startup:.1f} s (not in the rows)", flush=True)
        engines = [("one", "one process", 1, []),
                   ("processes", f"--processes {args.processes}", args.processes,
                    ["--processes", str(args.processes)]),
                   ("ray", f"--engine ray, {args.actors} actors", args.actors,
                    ["--engine", "ray", "--address", address, "--actors", str(args.actors)])]
        print(f"{'model':<12} {'engine':<24} {'seconds':>8} {'images/s':>9} {'vs one':>7} {'vs procs':>9} "
              f"{'max |d|':>9}  load", flush=True)
        for model in args.models:
            outs, seconds = {}, {}
            for key, name, workers, flags in engines:
                out = tmp / f"{model.name}-{key}.jsonl"
                l0 = load()
                seconds[key] = run_command(["--model", str(model), "--images", str(tmp / "images"), *flags], out)
                outs[key] = by_id(out)
                if len(outs[key]) != n:
                    raise SystemExit(f"{out}: {len(outs[key])} rows for {n} images")
                row = {"model": str(model.relative_to(ROOT) if model.is_relative_to(ROOT) else model),
                       "engine": name, "workers": workers, "seconds": round(seconds[key], 2),
                       "images_per_s": round(n / seconds[key], 1),
                       "vs_one_process": round(seconds["one"] / seconds[key], 2),
                       "vs_processes": round(seconds["processes"] / seconds[key], 2) if key == "ray" else None,
                       "max_abs_difference_vs_one_process": max_difference(outs["one"], outs[key]),
                       "load_average": [round(l0, 2), round(load(), 2)]}
                rows.append(row)
                vs_procs = "" if row["vs_processes"] is None else f"{row['vs_processes']:.2f}x"
                print(f"{model.name:<12} {name:<24} {seconds[key]:>8.2f} {row['images_per_s']:>9.1f} "
                      f"{row['vs_one_process']:>6.2f}x {vs_procs:>9} {row['max_abs_difference_vs_one_process']:>9.1e}"
                      f"  {l0:.2f} -> {load():.2f}", flush=True)
        ray.shutdown()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "benchmark": "cleanmap score: one process vs --processes vs --engine ray, images per second",
        "data": data, "images": n, "machine": machine,
        "ray": args.ray_address or f"local ray.init(num_cpus={args.num_cpus})", "ray_startup_s": round(startup, 2),
        "clock": "wall clock of the whole command (imports, model loading, scoring, merged output)",
        "rows": rows, "note": "measured on this machine; other jobs may share its cores (see load_average)",
    }, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
