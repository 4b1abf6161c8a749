"""Teacher vs distilled student on one held-out set: alignment, agreement, size, speed, memory.

    python eval/distill_benchmark.py --teacher TEACHER_EXPORT --student STUDENT_EXPORT \
        --data HELD_OUT_DATASET [--max-images 400] [--batch-size 16] [--device cpu] [--repeats 3]

Each model is measured in its own fresh process (``multiprocessing`` spawn), so its peak memory
is its own: the process's peak resident set (and peak CUDA memory on a GPU), beside the same
figure just before the model was loaded. Both score the same decoded images with their
``score_images`` (the path ``cleanmap score`` runs); images/s is the best of ``--repeats`` timed
passes after one warm-up batch (image decoding is not timed). Both use the teacher's scoring
config, so GCS/DPCS have one definition.

Reported, in one table and ``eval/results/distill_benchmark.json``:

* alignment with the dataset's labels (``cleanmap_train.evaluation.alignment_report``): DPCS/GCS
  SRCC, MAE and the paper's mean-ratio accuracy, per model. For synthetic data the labels are
  the generator's oracle labels, not human ratings;
* agreement of the student with the teacher: SRCC / PLCC / MAE of DPCS and GCS, mean
  KL(teacher || student) of the 11-way distributions over images and factors (rows' stored
  distributions; student probabilities floored at 1e-12), KL of C_L, exact agreement of the
  final integer factor scores, and SRCC of the raw outputs (E[S_f] per factor, C_L) before
  VACW, ceil and the piecewise DPCS. A correlation is reported as null when one side is constant
  (e.g. a teacher whose C_L saturates at 1 gives every image the same DPCS on the paper's
  ``c_l`` route); ``--visibility-route distribution`` scores S_L from the visibility prompt instead;
* parameters, images/s (and the speed-up), peak memory.

The held-out set must not overlap the data the student was distilled on (e.g. a synthetic set
generated with another seed). Nothing here is the paper's result: the paper distils no student.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
KL_FLOOR = 1e-12


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def load_held_out(path: str, split: str | None, max_images: int | None):
    import datasets

    ds = datasets.load_from_disk(path)
    if isinstance(ds, datasets.DatasetDict):
        name = split or next((s for s in ("test", "validation") if s in ds), None)
        if name is None or name not in ds:
            raise SystemExit(f"{path}: a DatasetDict; pass --split (splits: {', '.join(ds)})")
        ds = ds[name]
    if max_images is not None:
        ds = ds.select(range(min(max_images, len(ds))))
    if len(ds) == 0:
        raise SystemExit(f"{path}: no rows")
    return ds


def measure(model_dir: str, scoring: dict, data: str, split: str | None, max_images: int | None,
            repeats: int, device: str, threads: int | None) -> dict:
    """In a fresh process: load one scorer, score the held-out images, time it, report its memory."""
    import torch

    if threads:
        torch.set_num_threads(threads)

    from cleanmap_train.config import from_dict
    from cleanmap_train.distill import count_parameters
    from cleanmap_train.scoring import ScoringConfig, load_scorer

    ds = load_held_out(data, split, max_images)
    images = [ds[i]["image"].convert("RGB") for i in range(len(ds))]
    ids = [str(v) for v in ds["id"]]
    cuda = device.startswith("cuda")
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    rss_before = _peak_rss_mib()
    config = from_dict(ScoringConfig, dict(scoring, device=device))
    scorer = load_scorer(model_dir, config=config, device=device)
    params = count_parameters(scorer.model)
    scorer.score_images(images[: config.batch_size])  # warm-up (allocator, kernels, caches)
    times, rows = [], None
    for _ in range(repeats):
        if cuda:
            torch.cuda.synchronize()
        t = time.perf_counter()
        rows = scorer.score_images(images)
        if cuda:
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    out = {"dir": model_dir, "model_type": json.loads((Path(model_dir) / "config.json").read_text())["model_type"],
           "params": params, "n_images": len(images), "seconds": times,
           "images_per_second": len(images) / min(times), "peak_rss_mib": round(_peak_rss_mib(), 1),
           "rss_before_model_mib": round(rss_before, 1), "torch_threads": torch.get_num_threads(),
           "rows": [{"id": i, **r} for i, r in zip(ids, rows, strict=True)]}
    if cuda:
        out["peak_cuda_mib"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return out


def _run_isolated(*args) -> dict:
    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(measure, *args).result()


def kl_rows(teacher_rows: list[dict], student_rows: list[dict], keys: tuple[str, ...]) -> dict:
    """Mean KL(teacher || student) of the 11-way distributions, per factor and overall; KL of C_L."""
    from scipy.special import rel_entr

    per = {}
    for k in keys:
        p = np.array([r["distributions"][k] for r in teacher_rows], np.float64)
        q = np.array([r["distributions"][k] for r in student_rows], np.float64)
        p, q = p / p.sum(1, keepdims=True), np.maximum(q, KL_FLOOR)
        q = q / q.sum(1, keepdims=True)
        per[k] = float(rel_entr(p, q).sum(1).mean())
    pc = np.clip([r["c_l"] for r in teacher_rows], KL_FLOOR, 1 - KL_FLOOR)
    qc = np.clip([r["c_l"] for r in student_rows], KL_FLOOR, 1 - KL_FLOOR)
    kl_c = rel_entr(pc, qc) + rel_entr(1 - pc, 1 - qc)
    return {"mean_kl": float(np.mean(list(per.values()))), "per_factor_kl": per, "mean_kl_c_l": float(kl_c.mean())}


def agreement(teacher_rows: list[dict], student_rows: list[dict], keys: tuple[str, ...]) -> dict:
    from cleanmap_train.evaluation.metrics import plcc_or_none, srcc_or_none

    out = {}
    for score in ("dpcs", "gcs"):
        t = np.array([r[score] for r in teacher_rows])
        s = np.array([r[score] for r in student_rows])
        out[score] = {"srcc": srcc_or_none(s, t), "plcc": plcc_or_none(s, t),
                      "mae": float(np.abs(s - t).mean()), "mean_teacher": float(t.mean()), "mean_student": float(s.mean())}
    exact = np.mean([[tr["factors"][k] == sr["factors"][k] for k in keys]
                     for tr, sr in zip(teacher_rows, student_rows, strict=True)])
    out["factor_score_exact_agreement"] = float(exact)
    # rank agreement of the raw model outputs, before VACW / ceil / the piecewise DPCS
    answers = np.arange(11)
    out["expected_score_srcc"] = {}
    for k in keys:
        t = np.array([np.dot(r["distributions"][k], answers) for r in teacher_rows])
        s = np.array([np.dot(r["distributions"][k], answers) for r in student_rows])
        out["expected_score_srcc"][k] = srcc_or_none(s, t)
    t = np.array([r["c_l"] for r in teacher_rows])
    s = np.array([r["c_l"] for r in student_rows])
    out["c_l_srcc"] = srcc_or_none(s, t)
    out["teacher_c_l_range"] = [float(t.min()), float(t.max())]
    out.update(kl_rows(teacher_rows, student_rows, keys))
    return out


def alignment(rows: list[dict], ds, scoring: dict, name: str, data_name: str) -> dict:
    from cleanmap_train.evaluation import alignment_report, describe_labels, human_rows_from_labels

    human, summary = human_rows_from_labels(ds)
    report = alignment_report(rows, human, data_description=f"{name} on {data_name}; {describe_labels(summary)}",
                              pred_name=name, human_name=f"{data_name} labels",
                              factor_set=scoring["factors_set"] if isinstance(scoring["factors_set"], str)
                              else tuple(scoring["factors_set"]),
                              weights=scoring["weights"] or None, variant=scoring["variant"], n_resamples=200)
    pick = ("srcc", "plcc", "mae", "within_1", "mean_ratio_accuracy", "mean_pred", "mean_human")
    return {s: {k: report[s].get(k) for k in pick} for s in ("dpcs", "gcs")} | {"data": report["data"]}


def table(result: dict) -> str:
    t, s, a = result["teacher"], result["student"], result["agreement"]
    def f(x, fmt="{:.3f}"):
        return "n/a" if x is None else fmt.format(x)
    lines = [
        f"{'':34s} {'teacher':>14s} {'student':>14s}",
        f"{'parameters':34s} {t['params']:>14,d} {s['params']:>14,d}   ({result['size_ratio']:.1f}x smaller)",
        f"{'images/s':34s} {t['images_per_second']:>14.1f} {s['images_per_second']:>14.1f}   "
        f"({result['speedup']:.1f}x faster)",
        f"{'peak RSS MiB (before model)':34s} {t['peak_rss_mib']:>7.0f} ({t['rss_before_model_mib']:.0f}) "
        f"{s['peak_rss_mib']:>7.0f} ({s['rss_before_model_mib']:.0f})",
    ]
    for score in ("dpcs", "gcs"):
        if a[score]["srcc"] is None:
            lines.append(f"note: {score.upper()} SRCC undefined: teacher {score.upper()} constant "
                         f"(mean {a[score]['mean_teacher']:.3f}) or student {score.upper()} constant")
    if "peak_cuda_mib" in t:
        lines.append(f"{'peak CUDA MiB':34s} {t['peak_cuda_mib']:>14.1f} {s['peak_cuda_mib']:>14.1f}")
    for score in ("dpcs", "gcs"):
        for k in ("srcc", "mae", "mean_ratio_accuracy"):
            lines.append(f"{score.upper() + ' vs labels ' + k:34s} {f(result['alignment']['teacher'][score][k]):>14s} "
                         f"{f(result['alignment']['student'][score][k]):>14s}")
    lines += [
        f"student vs teacher: DPCS SRCC {f(a['dpcs']['srcc'])}, PLCC {f(a['dpcs']['plcc'])}, MAE {f(a['dpcs']['mae'])}; "
        f"GCS SRCC {f(a['gcs']['srcc'])}",
        f"student vs teacher: mean KL(teacher||student) {a['mean_kl']:.4f} nats over {len(a['per_factor_kl'])} factors, "
        f"C_L KL {a['mean_kl_c_l']:.4f}, exact factor-score agreement {a['factor_score_exact_agreement']:.3f}",
        "student vs teacher: SRCC of E[S_f] " + ", ".join(f"{k} {f(v)}" for k, v in a["expected_score_srcc"].items())
        + f"; C_L SRCC {f(a['c_l_srcc'])} (teacher C_L in [{a['teacher_c_l_range'][0]:.4f}, "
        f"{a['teacher_c_l_range'][1]:.4f}])",
        f"data: {result['data']}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--teacher", required=True, help="exported teacher directory")
    p.add_argument("--student", required=True, help="exported (or final/) student directory")
    p.add_argument("--data", required=True, help="held-out dataset (save_to_disk) not used for distillation")
    p.add_argument("--split", default=None, help="split of a DatasetDict (default: test, else validation)")
    p.add_argument("--max-images", type=int, default=400, help="images scored (default 400)")
    p.add_argument("--batch-size", type=int, default=16, help="images per forward, both models")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (both models)")
    p.add_argument("--repeats", type=int, default=3, help="timed passes per model (best is reported)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch intra-op threads of both models on a CPU (default 1, as the CPU recipes: on "
                        "shared cores more threads spin-wait; 0 = torch's default)")
    p.add_argument("--visibility-route", choices=("c_l", "distribution"), default=None,
                   help="S_L route for both models (default: the teacher's scoring config; c_l is the paper's)")
    p.add_argument("--out", type=Path, default=RESULTS / "distill_benchmark.json", help="JSON output")
    args = p.parse_args(argv)

    from cleanmap_train.config import from_dict, to_dict
    from cleanmap_train.scoring import ScoringConfig

    for d in (args.teacher, args.student):
        if not (Path(d) / "config.json").is_file():
            raise SystemExit(f"{d}: not a model directory (no config.json)")
    scoring = to_dict(ScoringConfig.for_directory(args.teacher, batch_size=args.batch_size,
                                                  visibility_route=args.visibility_route))
    ds = load_held_out(args.data, args.split, args.max_images)
    sources = Counter(str(v) for v in ds["source"]) if "source" in ds.column_names else Counter({"unknown": len(ds)})
    data_name = f"{args.data} ({len(ds)} images; sources {dict(sources)})"
    synthetic = all(s.startswith("synth") for s in sources)
    print(f"scoring {len(ds)} images with the teacher, then the student, each in its own process ...", file=sys.stderr)
    run = (scoring, args.data, args.split, args.max_images, args.repeats, args.device, args.threads or None)
    teacher = _run_isolated(args.teacher, *run)
    student = _run_isolated(args.student, *run)
    keys = from_dict(ScoringConfig, scoring).factor_keys
    result = {
        "benchmark": "distillation: teacher vs student",
        "data": (f"{data_name}; " + ("synthetic images from cleanmap_train.data.synth with the generator's oracle labels, "
                                     "not human ratings and not the paper's data" if synthetic else "labels as imported")),
        "device": args.device, "threads": teacher["torch_threads"], "batch_size": args.batch_size,
        "repeats": args.repeats, "scoring_config": scoring,
        "teacher": {k: v for k, v in teacher.items() if k != "rows"},
        "student": {k: v for k, v in student.items() if k != "rows"},
        "size_ratio": teacher["params"] / student["params"],
        "speedup": student["images_per_second"] / teacher["images_per_second"],
        "agreement": agreement(teacher["rows"], student["rows"], keys),
        "alignment": {"teacher": alignment(teacher["rows"], ds, scoring, "teacher", data_name),
                      "student": alignment(student["rows"], ds, scoring, "student", data_name)},
    }
    print(table(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
