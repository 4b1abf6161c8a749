"""What a deployment costs, per model form, on this machine's CPU.

    python eval/bench_deploy.py --teacher TEACHER_EXPORT --student STUDENT_DIR --data HELD_OUT \
        [--max-images 64] [--threads 1] [--repeats 3] [--work DIR]

Forms: the teacher MLLM as exported (base + LoRA adapter), the merged teacher (``cleanmap export
--merge-lora``), the student in PyTorch, the student in ONNX Runtime (``--format onnx``) and its
static int8 file (``--quantize int8``: QDQ, calibrated on real photos); the derived forms are exported into
``--work`` with the library's own export (so each passed its parity check; the int8 file's parity
is reported in the table). Each form is measured in its own fresh process (``multiprocessing``
spawn), so its peak resident set is its own, on the same decoded held-out images through
``score_images`` (the path ``cleanmap score`` runs; preprocessing included, image decoding not):

* ms/image at batch 1: median over the images, each scored alone;
* images/s at batch 32: best of ``--repeats`` passes over all images after one warm-up batch;
* peak RSS (and RSS before the model was loaded: the interpreter, torch and the decoded images),
  parameters (torch parameters; for ONNX the elements of the graph's initialisers) and the
  weights on disk (the safetensors files; the one .onnx file the form scores with); the resident
  set the model and its scoring added (RSS after the timed passes minus RSS before loading it);
* agreement with the teacher as exported: DPCS SRCC and MAE, exact agreement of the integer
  factor scores, max |delta p| of the 11-way distributions (docs/method.md, "GCS and DPCS").

Prints one table and writes ``eval/results/bench_deploy.json``. Nothing here is the paper's result.

    python eval/bench_deploy.py --student STUDENT_DIR --quantized-only [--data HELD_OUT] [--repeats 5]

compares the ONNX forms alone on a shared machine: float32, int8 dynamic (``quantize_dynamic``, the
form the export no longer offers) and int8 static, each session opened in one process and timed
in turn, round after round (``--repeats``), with the load average beside each round, so that the
other jobs on the cores weigh on every form alike; and the agreement of each int8 form with
float32 (E[S] SRCC per factor, DPCS SRCC, max |delta p|), every image scored alone (batch 1).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from cleanmap_train.scoring.speed import THROUGHPUT_BATCH, ms_per_image_batch1, scorer_speed, warm_up

RESULTS = Path(__file__).resolve().parent / "results"


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _rss_now_mib() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def _cpu_name() -> str:
    import platform

    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _parameters(scorer) -> int:
    if hasattr(scorer, "onnx_file"):
        import onnx

        return int(sum(np.prod(t.dims) for t in onnx.load(str(scorer.onnx_file)).graph.initializer))
    return sum(p.numel() for p in scorer.model.parameters())


def measure(model_dir: str, scoring: dict, data: str, max_images: int, repeats: int, threads: int) -> dict:
    """In a fresh process: open one form, time batch 1 and batch 32, report memory and rows."""
    import torch

    torch.set_num_threads(threads)
    import datasets

    from cleanmap_train.config import from_dict
    from cleanmap_train.scoring import ScoringConfig, load_scorer

    ds = datasets.load_from_disk(data)
    ds = ds.select(range(min(max_images, len(ds))))
    images = [ds[i]["image"].convert("RGB") for i in range(len(ds))]
    rss_before = _peak_rss_mib()
    now_before = _rss_now_mib()
    config = from_dict(ScoringConfig, dict(scoring, device="cpu", batch_size=THROUGHPUT_BATCH, dtype="auto"))
    if json.loads((Path(model_dir) / "config.json").read_text())["model_type"] == "cleanmap_student_onnx":
        from cleanmap_train.distill.onnx_scorer import OnnxStudentScorer

        scorer = OnnxStudentScorer(model_dir, config, threads=threads)  # the same thread budget as torch
    else:
        scorer = load_scorer(model_dir, config=config, device="cpu")
    warm_up(scorer, images)
    batch1 = ms_per_image_batch1(scorer, images)
    times, rows = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        rows = scorer.score_images(images)
        times.append(time.perf_counter() - t)
    return {"dir": model_dir, "params": _parameters(scorer), "n_images": len(images),
            "ms_per_image_batch1": batch1,
            "images_per_second_batch32": len(images) / min(times),
            "peak_rss_mib": round(_peak_rss_mib(), 1), "rss_before_model_mib": round(rss_before, 1),
            "rss_added_mib": round(_rss_now_mib() - now_before, 1),
            "bytes_on_disk": (scorer.onnx_file.stat().st_size if hasattr(scorer, "onnx_file") else
                              sum(p.stat().st_size for p in Path(model_dir).rglob("*.safetensors"))),
            "rows": rows}


def _isolated(*args) -> dict:
    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(measure, *args).result()


def agreement(teacher_rows: list[dict], rows: list[dict], keys: tuple[str, ...]) -> dict:
    """DPCS SRCC / MAE against the teacher, exact integer factor-score agreement, max |delta p|."""
    from cleanmap_train.evaluation.metrics import srcc_or_none

    t = np.array([r["dpcs"] for r in teacher_rows])
    s = np.array([r["dpcs"] for r in rows])
    srcc = srcc_or_none(s, t)
    exact = float(np.mean([[a["factors"][k] == b["factors"][k] for k in keys]
                           for a, b in zip(teacher_rows, rows, strict=True)]))
    dp = max(float(np.abs(np.asarray(a["distributions"][k]) - np.asarray(b["distributions"][k])).max())
             for a, b in zip(teacher_rows, rows, strict=True) for k in keys)
    return {"dpcs_srcc": srcc, "dpcs_mae": float(np.abs(s - t).mean()), "factor_exact": exact, "max_abs_delta_p": dp}


def export_forms(teacher: Path, student: Path, work: Path) -> dict[str, tuple[str, dict | None]]:
    """The five forms: name -> (directory, export report or None for the given directories)."""
    from cleanmap_train.scoring import export_checkpoint

    forms = {"teacher MLLM": (str(teacher), None)}
    merged = work / "teacher_merged"
    forms["teacher merged"] = (str(merged), export_checkpoint(teacher, merged, merge_lora=True, overwrite=True,
                                                              device="cpu"))
    forms["student PyTorch"] = (str(student), None)
    for name, quantize in (("student ONNX", None), ("student ONNX int8", "int8")):
        d = work / name.replace(" ", "_")
        forms[name] = (str(d), export_checkpoint(student, d, format="onnx", quantize=quantize, overwrite=True))
    return forms


def quantized_forms(student: Path, work: Path) -> dict[str, Path]:
    """float32, int8 dynamic and int8 static ONNX directories of ``student`` (exported into ``work``)."""
    import shutil

    from onnxruntime.quantization import QuantType, quantize_dynamic

    from cleanmap_train.scoring import export_checkpoint

    static = work / "student_ONNX_int8"
    export_checkpoint(student, static, format="onnx", quantize="int8", overwrite=True)
    fp32, dynamic = work / "student_ONNX", work / "student_ONNX_int8_dynamic"
    for d, onnx_file in ((fp32, "model.onnx"), (dynamic, "model.int8_dynamic.onnx")):
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(static, d)
        cfg = json.loads((d / "config.json").read_text())
        cfg["onnx"]["file"] = onnx_file
        (d / "config.json").write_text(json.dumps(cfg, indent=2) + "\n")
    quantize_dynamic(str(fp32 / "model.onnx"), str(dynamic / "model.int8_dynamic.onnx"), weight_type=QuantType.QInt8)
    return {"float32": fp32, "int8 dynamic": dynamic, "int8 static": static}


def compare_quantized(forms: dict[str, Path], images: list, repeats: int, threads: int) -> dict:
    """All forms in this process, timed in turn for ``repeats`` rounds; agreement with float32."""
    import os

    from cleanmap_train.distill.onnx_scorer import OnnxStudentScorer
    from cleanmap_train.evaluation.metrics import srcc_or_none

    scorers = {name: OnnxStudentScorer(d, threads=threads) for name, d in forms.items()}
    for sc in scorers.values():
        warm_up(sc, images)
    rounds = []
    for _ in range(repeats):
        r = {"load_average_1min": os.getloadavg()[0]}
        for name, sc in scorers.items():
            r[name] = scorer_speed(sc, images)
        rounds.append(r)
    rows = {name: [sc.score_images([im])[0] for im in images] for name, sc in scorers.items()}
    keys = scorers["float32"].config.factor_keys
    out = {"rounds": rounds, "forms": {}}
    for name, sc in scorers.items():
        ref, mine = rows["float32"], rows[name]
        e = {k: srcc_or_none(np.array([_expected(r, k) for r in mine]), np.array([_expected(r, k) for r in ref]))
             for k in keys}
        out["forms"][name] = {
            "bytes_on_disk": sc.onnx_file.stat().st_size,
            "median_ms_per_image_batch1": statistics.median(r[name]["ms_per_image_batch1"] for r in rounds),
            "median_images_per_second_batch32": statistics.median(r[name]["images_per_second_batch32"]
                                                                  for r in rounds),
            "expected_score_srcc_vs_float32": e,
            "agreement_vs_float32": agreement(ref, mine, keys)}
    return out


def _expected(row: dict, key: str) -> float:
    """E[S] of one factor's 11-way distribution in a row."""
    return float(np.dot(row["distributions"][key], np.arange(11)))


def quantized_table(result: dict) -> str:
    lines = ["| ONNX form | MB | ms/image (b=1) per round | images/s (b=32) per round | median ms (b=1) | "
             "median images/s (b=32) | DPCS SRCC vs float32 | min E[S] SRCC vs float32 | max abs delta p |",
             "|" + "---|" * 9]
    for name, m in result["forms"].items():
        per = [r[name] for r in result["rounds"]]
        e = [v for v in m["expected_score_srcc_vs_float32"].values() if v is not None]
        a = m["agreement_vs_float32"]
        ms = " / ".join(f"{p['ms_per_image_batch1']:.2f}" for p in per)
        ips = " / ".join(f"{p['images_per_second_batch32']:.0f}" for p in per)
        lines.append(f"| {name} | {m['bytes_on_disk'] / 1e6:.2f} | {ms} | {ips} | "
                     f"{m['median_ms_per_image_batch1']:.2f} | {m['median_images_per_second_batch32']:.0f} | "
                     f"{'-' if a['dpcs_srcc'] is None else format(a['dpcs_srcc'], '.4f')} | {min(e) if e else float('nan'):.4f} | {a['max_abs_delta_p']:.2e} |")
    loads = " / ".join(f"{r['load_average_1min']:.1f}" for r in result["rounds"])
    return "\n".join(lines) + f"\n\nload average (1 min) at the start of each round: {loads}"


def table(result: dict) -> str:
    def f(x, fmt="{:.3f}"):
        return "n/a" if x is None else fmt.format(x)

    head = (f"| {'form':18s} | params | MB on disk | ms/image (b=1) | images/s (b=32) | peak RSS MiB (before model) | RSS added MiB | "
            "DPCS SRCC vs teacher | DPCS MAE | factor scores equal | max abs delta p | export parity |")
    lines = [head, "|" + "---|" * 12]
    for name, m in result["forms"].items():
        a = m["agreement"]
        lines.append(f"| {name:18s} | {m['params']:,} | {m['bytes_on_disk'] / 1e6:.2f} | {m['ms_per_image_batch1']:.2f} | "
                     f"{m['images_per_second_batch32']:.1f} | {m['peak_rss_mib']:.0f} ({m['rss_before_model_mib']:.0f}) | "
                     f"{m['rss_added_mib']:.0f} | "
                     f"{f(a['dpcs_srcc'])} | "
                     f"{a['dpcs_mae']:.3f} | {a['factor_exact']:.3f} | {a['max_abs_delta_p']:.2e} | "
                     f"{m.get('export_parity', 'n/a')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--teacher", type=Path, default=Path("runs/demo/model"), help="exported teacher directory")
    p.add_argument("--student", type=Path, required=True, help="student directory (RUN/final or its export)")
    p.add_argument("--data", default="runs/demo/data/heldout", help="held-out dataset (save_to_disk)")
    p.add_argument("--max-images", type=int, default=64, help="images scored per form (default 64)")
    p.add_argument("--threads", type=int, default=1, help="intra-op threads of every form (default 1)")
    p.add_argument("--repeats", type=int, default=3, help="timed batch-32 passes (best is reported)")
    p.add_argument("--work", type=Path, default=None, help="where the derived forms are exported (default: a temp dir)")
    p.add_argument("--out", type=Path, default=None,
                   help="JSON output (default eval/results/bench_deploy.json, or bench_deploy_int8.json)")
    p.add_argument("--quantized-only", action="store_true",
                   help="only the ONNX forms (float32, int8 dynamic, int8 static), in one process, in turn")
    args = p.parse_args(argv)
    if args.quantized_only:
        return main_quantized(args)
    args.out = args.out or RESULTS / "bench_deploy.json"

    from cleanmap_train.config import from_dict, to_dict
    from cleanmap_train.scoring import ScoringConfig
    from cleanmap_train.scoring.export import resolve_checkpoint

    teacher, student = resolve_checkpoint(args.teacher), resolve_checkpoint(args.student)
    scoring = to_dict(ScoringConfig.for_directory(teacher))
    keys = from_dict(ScoringConfig, scoring).factor_keys
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        print(f"exporting the derived forms into {work} ...", file=sys.stderr)
        forms = export_forms(teacher, student, work)
        measured = {}
        for name, (d, report) in forms.items():
            print(f"measuring {name} ({d}) in its own process ...", file=sys.stderr)
            m = _isolated(d, scoring, args.data, args.max_images, args.repeats, args.threads)
            if report is not None:
                variants = report.get("variants") or []
                par = variants[0]["parity"] if variants else report["parity"]
                m["export_parity"] = f"{par['max_abs_delta_p']:.1e}"
            measured[name] = m
    teacher_rows = measured["teacher MLLM"]["rows"]
    for m in measured.values():
        m["agreement"] = agreement(teacher_rows, m.pop("rows"), keys)
    result = {"benchmark": "deployment forms", "machine": f"{_cpu_name()}, {args.threads} thread(s)", "data": f"{args.data} (first {args.max_images} images)",
              "scoring_config": scoring, "throughput_batch": THROUGHPUT_BATCH, "repeats": args.repeats,
              "forms": measured}
    print(table(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


def main_quantized(args) -> int:
    import datasets

    from cleanmap_train.scoring.export import resolve_checkpoint

    student = resolve_checkpoint(args.student)
    ds = datasets.load_from_disk(args.data)
    images = [ds[i]["image"].convert("RGB") for i in range(min(args.max_images, len(ds)))]
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        result = compare_quantized(quantized_forms(student, work), images, args.repeats, args.threads)
    result.update(benchmark="ONNX float32 vs int8", machine=f"{_cpu_name()}, {args.threads} thread(s)",
                  data=f"{args.data} (first {len(images)} images)", student=str(student))
    print(quantized_table(result))
    out = args.out or RESULTS / "bench_deploy_int8.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
