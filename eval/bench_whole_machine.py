"""The whole machine, end to end: ``cleanmap train`` and ``cleanmap score`` with their defaults, on all
cores and pinned to one (``taskset -c 0``), side by side in one run, at one or more sizes.

    python eval/bench_whole_machine.py                                   # 300 images, 120 + 120 steps; 2,000, 400 + 400
    python eval/bench_whole_machine.py --sizes 300:120:120 --docs docs/training.md

For each size (``IMAGES:PRETRAIN_STEPS:STEPS``) renders the synthetic images (balanced mix, seed 0, at
the recipe's input size), then for each setting runs, as a user would, the commands in fresh processes
and times them by the wall clock, start-up, feature extraction and model loading included, with the CPU
seconds they and every process they started used (``getrusage(RUSAGE_CHILDREN)``), after an untimed import of the framework that warms the page cache:

* ``cleanmap train --config recipes/tiny_cpu.yaml --data DATA --output-dir OUT pretrain.steps=P
  run.max_steps=S`` (the recipe's defaults otherwise: ``run.processes: auto``, which starts one process
  per core where the run's estimated work pays for their start, cleanmap_train/train/launch.py; a
  fresh feature cache each time, so both settings extract the tower tokens);
* ``cleanmap export`` of its ``final/`` (not timed), then ``cleanmap score --model EXPORT --images
  DATA --out scores.jsonl`` (its defaults: one process), and the same with ``--processes auto``.

The single-core setting prefixes each command with ``taskset -c 0`` (the framework then sees one
core: ``os.sched_getaffinity``). Besides the commands, the run's own summary gives each stage's
seconds (tower-token extraction, tower pretraining, prompt fine-tuning, held-out monitor) and the
processes ``auto`` started; where the two settings started different counts, the start of the
processes is what the stages saved plus the whole command's difference. Prints a table per size with
the load average before and after each command, writes ``eval/results/bench_whole_machine.json`` and,
with ``--docs FILE``, the tables into FILE between its ``bench_whole_machine`` markers. On a machine
shared with other jobs the times are upper bounds (the load column says how loaded); the CPU seconds
are less affected. Timings are of this machine, on synthetic images, not the paper's.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- bench_whole_machine: begin -->", "<!-- bench_whole_machine: end -->"
JOBS = ("train", "score", "score --processes auto")
#: the in-run stages of the training summary: (name, where in train_summary.json)
STAGES = (("tower-token extraction", ("feature_cache", "seconds")), ("tower pretraining", ("pretrain", "train_seconds")),
          ("prompt fine-tuning", ("train_seconds",)), ("held-out monitor", ("eval_seconds",)))


def size(text: str) -> tuple[int, int, int]:
    try:
        images, pretrain, steps = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected IMAGES:PRETRAIN_STEPS:STEPS, got {text!r}") from None
    if min(images, pretrain, steps) < 1:
        raise argparse.ArgumentTypeError(f"{text}: every number must be >= 1")
    return images, pretrain, steps


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=size, nargs="+", default=[(300, 120, 120), (2000, 400, 400)],
                   metavar="IMAGES:PRETRAIN:STEPS", help="default 300:120:120 2000:400:400")
    p.add_argument("--out", type=Path, default=ROOT / "eval" / "results" / "bench_whole_machine.json")
    p.add_argument("--docs", type=Path, help="write the tables into this Markdown file between its markers")
    return p.parse_args(argv)


def load() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str], log: Path) -> dict:
    before, t0, c0 = load(), time.perf_counter(), children_cpu()
    with log.open("w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1")).returncode
    if rc != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {rc}; see {log}")
    return {"seconds": round(time.perf_counter() - t0, 2), "cpu_seconds": round(children_cpu() - c0, 2),
            "load_before": before, "load_after": load()}


def _get(summary: dict, keys: tuple[str, ...]) -> float | None:
    for k in keys:
        summary = summary.get(k) if isinstance(summary, dict) else None
    return None if summary is None else round(float(summary), 2)


def measure_size(cleanmap: str, recipe: Path, image_size: int, work: Path, images: int, pretrain: int,
                 steps: int) -> dict:
    from cleanmap_train.data.synth import generate_dataset

    data = work / "data"
    generate_dataset(images, 0, image_size, num_proc=2).save_to_disk(str(data))
    cores = len(os.sched_getaffinity(0))
    # not timed: the first command would otherwise read the modules from disk and the others from the page cache
    subprocess.run([sys.executable, "-c", "import cleanmap_train.train, cleanmap_train.scoring.runner_processes"],
                   check=True)
    results = {}
    for name, prefix in ((f"{cores} cores", []), ("1 core (taskset -c 0)", ["taskset", "-c", "0"])):
        out = work / name.split()[0]
        shutil.rmtree(data / "tower_features", ignore_errors=True)
        train = timed(prefix + [cleanmap, "train", "--config", str(recipe), "--data", str(data), "--output-dir",
                                str(out), f"pretrain.steps={pretrain}", f"run.max_steps={steps}",
                                "run.progress_bar=false"], work / f"{out.name}-train.log")
        subprocess.run([cleanmap, "export", "--checkpoint", str(out / "final"), "--out", str(out / "export")],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        score = timed(prefix + [cleanmap, "score", "--model", str(out / "export"), "--images", str(data), "--out",
                                str(out / "scores.jsonl"), "--no-progress"], work / f"{out.name}-score.log")
        (out / "scores.jsonl").unlink()
        score_auto = timed(prefix + [cleanmap, "score", "--model", str(out / "export"), "--images", str(data), "--out",
                                     str(out / "scores.jsonl"), "--no-progress", "--processes", "auto"],
                           work / f"{out.name}-score-auto.log")
        summary = json.loads((out / "train_summary.json").read_text())
        results[name] = {"train": train, "score": score, "score --processes auto": score_auto,
                         "train_processes": summary.get("processes", 1),
                         "stages": {stage: _get(summary, keys) for stage, keys in STAGES}}
        shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(data, ignore_errors=True)
    many, one = results[f"{cores} cores"], results["1 core (taskset -c 0)"]
    speed = {job: round(one[job]["seconds"] / many[job]["seconds"], 2) for job in JOBS}
    start = None
    if many["train_processes"] != one["train_processes"] and all(
            v is not None for r in (many, one) for v in r["stages"].values()):
        saved = sum(one["stages"].values()) - sum(many["stages"].values())
        start = round(saved + many["train"]["seconds"] - one["train"]["seconds"], 2)
    return {"images": images, "pretrain_steps": pretrain, "steps": steps, "cores": cores, "results": results,
            "speed_up": speed, "train_start_seconds": start}


def table(r: dict, image_size: int) -> list[str]:
    cores = r["cores"]
    many, one = r["results"][f"{cores} cores"], r["results"]["1 core (taskset -c 0)"]
    lines = [f"{r['images']} synthetic images at {image_size} px; train {r['pretrain_steps']} + {r['steps']} steps "
             f"(recipes/tiny_cpu.yaml defaults: {many['train_processes']} process(es) on {cores} cores, "
             f"{one['train_processes']} on 1), then score them", "",
             f"| command | {cores} cores, s | 1 core, s | speed-up | CPU s, {cores} cores / 1 core | load before / after |",
             "|---|---|---|---|---|---|"]
    for job in JOBS:
        lines.append(f"| cleanmap {job} | {many[job]['seconds']} | {one[job]['seconds']} | {r['speed_up'][job]}x | "
                     f"{many[job]['cpu_seconds']} / {one[job]['cpu_seconds']} | "
                     f"{many[job]['load_before']:.1f}/{many[job]['load_after']:.1f}, "
                     f"{one[job]['load_before']:.1f}/{one[job]['load_after']:.1f} |")
    for stage, _ in STAGES:
        a, b = many["stages"][stage], one["stages"][stage]
        lines.append(f"| (in train) {stage} | {'-' if a is None else a} | {'-' if b is None else b} | "
                     f"{'-' if not a or not b else f'{b / a:.2f}x'} | | |")
    if r["train_start_seconds"] is not None:
        lines += ["", f"Start of the training processes (the stages' saving plus the command's difference): "
                      f"{r['train_start_seconds']} s."]
    return lines


def write_docs(path: Path, text: str) -> None:
    from cleanmap_train.atomic import write_text

    doc = path.read_text()
    if BEGIN not in doc or END not in doc:
        raise SystemExit(f"{path}: no {BEGIN} ... {END} markers to write the tables between")
    head, rest = doc.split(BEGIN, 1)
    write_text(path, head + BEGIN + "\n" + text + "\n" + END + rest.split(END, 1)[1])


def main(argv=None) -> int:
    args = parse_args(argv)
    from cleanmap_train.atomic import write_json
    from cleanmap_train.model import load_architecture
    from cleanmap_train.train import load_recipe

    cleanmap = str(Path(sys.executable).with_name("cleanmap"))
    recipe = ROOT / "recipes" / "tiny_cpu.yaml"
    image_size = load_architecture(load_recipe(recipe).model.architecture).vision.image_size
    rows, blocks = [], []
    for images, pretrain, steps in args.sizes:
        with tempfile.TemporaryDirectory(prefix="bench_whole_machine-") as work:
            r = measure_size(cleanmap, recipe, image_size, Path(work), images, pretrain, steps)
        rows.append(r)
        blocks.append("\n".join(table(r, image_size)))
        print(blocks[-1] + "\n", flush=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_json(args.out, {"image_size": image_size, "sizes": rows})
    if args.docs is not None:
        command = "python eval/bench_whole_machine.py --sizes " + " ".join(f"{i}:{p}:{s}" for i, p, s in args.sizes)
        write_docs(args.docs, f"`{command}`, {time.strftime('%Y-%m-%d')}:\n\n" + "\n\n".join(blocks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
