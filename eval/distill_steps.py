"""Student agreement against distillation length (and any recipe setting): where it stops improving.

    python eval/distill_steps.py --teacher TEACHER_EXPORT --data TRAIN_DATASET --heldout HELD_OUT \
        --steps 50 100 200 400 [--grid distill.clarity_logit_weight=0,0.5,2] \
        [--grid model.overrides.vision.image_size=128,160,192] [--speed] [--set run.batch_size=32 ...] \
        [--out eval/results/distill_steps.json]

For every step count (and every combination of ``--grid`` values) it runs the real entry point
(``cleanmap train --config recipes/distill_student.yaml``) for that many steps, a full schedule of
its own (warmup and cosine decay fitted to the length, as a run of that length would be), with one
teacher cache shared by all runs (the teacher scores each image once). The final student then
scores ``--heldout`` (images the student never saw) and is compared with the teacher's rows of the
same images (:func:`cleanmap_train.evaluation.agreement.student_agreement`): DPCS SRCC, E[S] SRCC
per factor, the share of images whose S_L equals the teacher's. ``--speed`` also exports ONNX
float32 and static int8 and times them on one thread (ms/image at batch 1, images/s at batch 32)
beside the teacher. Prints one table and writes the JSON.

``--eval-every N`` is the cheap form: one run per ``--grid`` combination, of the longest
``--steps``, whose held-out evaluation (the training loop's, on the recipe's held-out split of
``--data``: the same agreement metrics) runs every N steps; the curve is of one schedule (the
learning rate at step k is not that of a run of k steps), so it shows where agreement stops
improving, not what a shorter run would reach.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RECIPE = REPO / "recipes" / "distill_student.yaml"
RESULTS = REPO / "eval" / "results"


def parse_grid(items: list[str]) -> list[tuple[str, list[str]]]:
    """``KEY=V1,V2`` -> ``[(KEY, [V1, V2])]`` (values kept as override text)."""
    out = []
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not values:
            raise SystemExit(f"--grid {item!r}: expected KEY=V1,V2,...")
        out.append((key, values.split(",")))
    return out


def score_rows(scorer, ds) -> tuple[list[dict], list]:
    """The scorer's rows of the dataset's images, and the decoded images (scored again by each student)."""
    images = [ds[i]["image"].convert("RGB") for i in range(len(ds))]
    return scorer.score_images(images), images


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--teacher", type=Path, required=True, help="exported teacher directory")
    p.add_argument("--data", type=Path, required=True, help="training dataset (save_to_disk) the student learns on")
    p.add_argument("--heldout", type=Path, required=True, help="held-out dataset (not in --data)")
    p.add_argument("--steps", type=int, nargs="+", required=True, help="distillation lengths to run")
    p.add_argument("--grid", action="append", default=[], help="KEY=V1,V2: also sweep a recipe key (repeatable)")
    p.add_argument("--set", action="append", default=[], help="KEY=VALUE recipe override for every run")
    p.add_argument("--recipe", type=Path, default=RECIPE)
    p.add_argument("--max-heldout", type=int, default=400)
    p.add_argument("--eval-every", type=int, default=None,
                   help="one run of the longest --steps, evaluated every N steps (the training loop's held-out split)")
    p.add_argument("--speed", action="store_true", help="export ONNX float32 + int8 and time them on one thread")
    p.add_argument("--timing-images", type=int, default=64)
    p.add_argument("--work", type=Path, default=None, help="where the runs go (default: a temporary directory)")
    p.add_argument("--out", type=Path, default=RESULTS / "distill_steps.json")
    args = p.parse_args(argv)

    import datasets
    import torch

    torch.set_num_threads(1)
    from cleanmap_train.cli import main as cleanmap
    from cleanmap_train.distill.onnx_scorer import OnnxStudentScorer
    from cleanmap_train.evaluation.agreement import student_agreement
    from cleanmap_train.scoring import ScoringConfig, export_checkpoint, load_scorer
    from cleanmap_train.scoring.speed import scorer_speed, warm_up

    work = args.work or Path(tempfile.mkdtemp(prefix="distill_steps_"))
    cache = work / "teacher_cache"
    config = ScoringConfig.for_directory(args.teacher, batch_size=32)
    keys = config.factor_keys
    ds = datasets.load_from_disk(str(args.heldout))
    ds = ds.select(range(min(args.max_heldout, len(ds))))
    teacher = load_scorer(args.teacher, config=config, device="cpu")
    teacher_rows, images = score_rows(teacher, ds)
    timing = images[: args.timing_images]
    results = {"benchmark": "distillation agreement against steps", "teacher": str(args.teacher),
               "data": str(args.data), "heldout": f"{args.heldout} ({len(ds)} images)", "recipe": str(args.recipe),
               "set": args.set, "factors": list(keys), "runs": []}
    if args.speed:
        warm_up(teacher, timing)
        results["teacher_speed"] = scorer_speed(teacher, timing)
    del teacher
    grid = parse_grid(args.grid)
    combos = list(itertools.product(*(v for _, v in grid))) or [()]
    lengths = [max(args.steps)] if args.eval_every else args.steps
    for combo in combos:
        for steps in lengths:
            setting = {k: v for (k, _), v in zip(grid, combo, strict=True)}
            name = "_".join([f"s{steps}", *(f"{k.split('.')[-1]}{v}" for k, v in setting.items())])
            out = work / name
            t = time.perf_counter()
            rc = cleanmap(["train", "--config", str(args.recipe), "--data", str(args.data), "--output-dir", str(out),
                           "--max-steps", str(steps), f"distill.teacher={args.teacher}", f"distill.cache_dir={cache}",
                           "run.progress_bar=false", "run.save_steps=null", f"run.eval_steps={args.eval_every or steps}",
                           "run.cpu_threads=1", "tracking.report_to=[]", *args.set,
                           *(f"{k}={v}" for k, v in setting.items())])
            seconds = time.perf_counter() - t
            if rc != 0:
                raise SystemExit(f"{name}: cleanmap train exited {rc}")
            student = load_scorer(out / "final", config=config, device="cpu")
            rows = student.score_images(images)
            run = {"name": name, "steps": steps, **setting, "train_seconds": round(seconds, 1),
                   "agreement": student_agreement(teacher_rows, rows, keys)}
            if args.eval_every:
                lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x.strip()]
                run["curve"] = [{k: v for k, v in m.items() if k == "step" or k.startswith("eval_")}
                                for m in lines if "eval_dpcs_srcc" in m or "eval_s_l_equal" in m]
            if args.speed:
                for form, q in (("onnx", None), ("onnx_int8", "int8")):
                    export_checkpoint(out / "final", out / form, format="onnx", quantize=q, overwrite=True)
                    s = OnnxStudentScorer(out / form, config, threads=1)
                    warm_up(s, timing)
                    run[form] = {**scorer_speed(s, timing),
                                 "agreement": student_agreement(teacher_rows, s.score_images(images), keys)}
            results["runs"].append(run)
            a = run["agreement"]
            print(f"{name}: DPCS SRCC {a['dpcs_srcc']}, min E[S] SRCC {a['min_factor_srcc']}, S_L equal "
                  f"{a['s_l_equal']:.3f} ({seconds:.0f} s)", file=sys.stderr)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(results, indent=2) + "\n")  # after every run: an interrupted sweep keeps its rows
    print(table(results))
    print(f"wrote {args.out}")
    return 0


def _f(v, d=3):
    return "n/a" if v is None else f"{v:.{d}f}"


def table(results: dict) -> str:
    keys = results["factors"]
    head = ["run", "train s", "DPCS SRCC", *(f"E[S] {k}" for k in keys), "S_L equal"]
    speed = "teacher_speed" in results
    if speed:
        head += ["int8 DPCS SRCC", "int8 S_L equal", "int8 ms (b=1)", "int8 img/s (b=32)", "x teacher"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results["runs"]:
        a = r["agreement"]
        cells = [r["name"], f"{r['train_seconds']:.0f}", _f(a["dpcs_srcc"]),
                 *(_f(a["expected_score_srcc"][k]) for k in keys), _f(a["s_l_equal"])]
        if speed:
            q = r["onnx_int8"]
            cells += [_f(q["agreement"]["dpcs_srcc"]), _f(q["agreement"]["s_l_equal"]),
                      f"{q['ms_per_image_batch1']:.2f}", f"{q['images_per_second_batch32']:.0f}",
                      f"{q['images_per_second_batch32'] / results['teacher_speed']['images_per_second_batch32']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    for r in results["runs"]:
        for m in r.get("curve", []):
            lines.append(f"  {r['name']} step {m['step']}: DPCS SRCC {_f(m.get('eval_dpcs_srcc'))}, min E[S] SRCC "
                         f"{_f(m.get('eval_min_factor_srcc'))}, S_L equal {_f(m.get('eval_s_l_equal'))} "
                         "(training loop's held-out split)")
    if speed:
        t = results["teacher_speed"]
        lines.append(f"teacher: {t['ms_per_image_batch1']:.2f} ms/image at batch 1, "
                     f"{t['images_per_second_batch32']:.0f} images/s at batch 32 (one thread)")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
