"""The whole machine, end to end: ``cleanmap train`` and ``cleanmap score`` with their defaults, on all
cores and pinned to one (``taskset -c 0``), side by side in one run.

    python eval/bench_whole_machine.py --images 300 --pretrain-steps 120 --steps 120

Renders ``--images`` synthetic images (balanced mix, seed 0, at the recipe's input size), then for each
setting runs, as a user would, the two commands in fresh processes and times them by the wall clock,
start-up, feature extraction and model loading included:

* ``cleanmap train --config recipes/tiny_cpu.yaml --data DATA --output-dir OUT pretrain.steps=P
  run.max_steps=S`` (the recipe's defaults otherwise: ``run.processes: auto``, one process per
  core; a fresh feature cache each time, so both settings extract the tower tokens);
* ``cleanmap export`` of its ``final/`` (not timed), then ``cleanmap score --model EXPORT --images
  DATA --out scores.jsonl`` (its defaults: one process), and the same with ``--processes auto``.

The single-core setting prefixes each command with ``taskset -c 0`` (the framework then sees one
core: ``os.sched_getaffinity``). Prints a table (seconds per command, speed-up) with the load
average before and after each, and writes ``eval/results/bench_whole_machine.json``. Timings are of
this machine, on synthetic images, not the paper's.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=int, default=300, help="synthetic images to train and score on (default 300)")
    p.add_argument("--pretrain-steps", type=int, default=120, help="first-stage steps (default 120)")
    p.add_argument("--steps", type=int, default=120, help="prompt fine-tuning steps (default 120)")
    p.add_argument("--out", type=Path, default=ROOT / "eval" / "results" / "bench_whole_machine.json")
    return p.parse_args(argv)


def load() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def timed(cmd: list[str], log: Path) -> dict:
    before, t0 = load(), time.perf_counter()
    with log.open("w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1")).returncode
    if rc != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {rc}; see {log}")
    return {"seconds": round(time.perf_counter() - t0, 2), "load_before": before, "load_after": load()}


def main(argv=None) -> int:
    args = parse_args(argv)
    from cleanmap_train.data.synth import generate_dataset
    from cleanmap_train.model import load_architecture
    from cleanmap_train.train import load_recipe

    cleanmap = str(Path(sys.executable).with_name("cleanmap"))
    recipe = ROOT / "recipes" / "tiny_cpu.yaml"
    size = load_architecture(load_recipe(recipe).model.architecture).vision.image_size
    work = Path(tempfile.mkdtemp(prefix="bench_whole_machine-"))
    data = work / "data"
    generate_dataset(args.images, 0, size, num_proc=2).save_to_disk(str(data))
    cores = len(os.sched_getaffinity(0))
    results = {}
    for name, prefix in ((f"{cores} cores", []), ("1 core (taskset -c 0)", ["taskset", "-c", "0"])):
        out = work / name.split()[0]
        shutil.rmtree(data / "tower_features", ignore_errors=True)
        train = timed(prefix + [cleanmap, "train", "--config", str(recipe), "--data", str(data), "--output-dir",
                                str(out), f"pretrain.steps={args.pretrain_steps}", f"run.max_steps={args.steps}",
                                "run.progress_bar=false"], work / f"{out.name}-train.log")
        subprocess.run([cleanmap, "export", "--checkpoint", str(out / "final"), "--out", str(out / "export")],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        score = timed(prefix + [cleanmap, "score", "--model", str(out / "export"), "--images", str(data), "--out",
                                str(out / "scores.jsonl")], work / f"{out.name}-score.log")
        (out / "scores.jsonl").unlink()
        score_auto = timed(prefix + [cleanmap, "score", "--model", str(out / "export"), "--images", str(data), "--out",
                                     str(out / "scores.jsonl"), "--processes", "auto"], work / f"{out.name}-score-auto.log")
        summary = json.loads((out / "train_summary.json").read_text())
        results[name] = {"train": train, "score": score, "score --processes auto": score_auto,
                         "train_processes": summary.get("processes")}
    many, one = results[f"{cores} cores"], results["1 core (taskset -c 0)"]
    jobs = ("train", "score", "score --processes auto")
    speed = {job: round(one[job]["seconds"] / many[job]["seconds"], 2) for job in jobs}
    lines = [f"{args.images} synthetic images at {size} px; train {args.pretrain_steps} + {args.steps} steps "
             f"(recipes/tiny_cpu.yaml defaults), then score them (cleanmap score defaults)", "",
             f"| command | {cores} cores, s | 1 core, s | speed-up | load before / after |", "|---|---|---|---|---|"]
    for job in jobs:
        lines.append(f"| cleanmap {job} | {many[job]['seconds']} | {one[job]['seconds']} | {speed[job]}x | "
                     f"{many[job]['load_before']:.1f}/{many[job]['load_after']:.1f}, "
                     f"{one[job]['load_before']:.1f}/{one[job]['load_after']:.1f} |")
    print("\n".join(lines))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from cleanmap_train.atomic import write_json

    write_json(args.out, {"images": args.images, "image_size": size, "pretrain_steps": args.pretrain_steps,
                          "steps": args.steps, "cores": cores, "results": results, "speed_up": speed})
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
