"""Score-runner data path: images/s of ``score_dataset`` with 0 and N DataLoader workers.

    python eval/bench_score_workers.py                          # tiny_cpu, real photos, 0 and 2 workers
    python eval/bench_score_workers.py --workers 0 1 2 4 --arch tiny --repeats 3

What ``cleanmap score --num-workers N`` does, end to end on the repository's real road photos
(``fixtures/real_images``: the photos, not the lane masks; JPEG and PNG from 256 x 256 to
1280 x 720): list the folder, decode each photo and put it through the model's transform (in the
scoring process with 0 workers, in N worker processes otherwise), score all 12 prompts, write
the JSONL rows. The model has random weights (speed does not depend on training). It also
times decoding + transform alone in one process (``decode_only``), the share of the work that
workers can take off the scoring process.

Each setting runs ``--repeats`` times after one warm-up into a fresh output file; the table
gives the median elapsed seconds (workers are other processes, so CPU seconds of this process
would not count them). Numbers are from this machine (its core count is printed), not the
paper's. JSON goes to ``eval/results/bench_score_workers.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arch", default="tiny_cpu", help="architecture (random weights), default tiny_cpu")
    p.add_argument("--workers", type=int, nargs="+", default=[0, 2], help="DataLoader worker counts to time")
    p.add_argument("--batch-size", type=int, default=8, help="images per forward pass")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per setting after one warm-up")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the scoring process")
    p.add_argument("--photos", type=Path, default=REPO / "fixtures" / "real_images")
    p.add_argument("--out", type=Path, default=REPO / "eval" / "results" / "bench_score_workers.json")
    return p.parse_args(argv)


def photo_list(root: Path, folder: Path) -> Path:
    """A file list of the photos under ``root`` (lane and road masks left out)."""
    from cleanmap_train.scoring.inputs import open_inputs

    items = [it for it in open_inputs(root) if not any(s in it.id for s in ("mask", "gt_binary", "gt_image"))]
    listing = folder / "photos.txt"
    listing.write_text("".join(f"{it.path.resolve()}\n" for it in items))
    return listing


def median_seconds(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from cleanmap_train.model import CleanMapModel, load_architecture
    from cleanmap_train.scoring import Scorer, ScoringConfig, score_dataset
    from cleanmap_train.scoring.inputs import open_inputs

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = CleanMapModel.from_config(load_architecture(args.arch), init="random").eval()
    scorer = Scorer(model, ScoringConfig(batch_size=args.batch_size, device="cpu"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        listing = photo_list(args.photos, tmp)
        inputs = open_inputs(listing)
        n = len(inputs)

        def decode_only():
            for item in inputs:
                scorer.image_transform(inputs.load(item))

        results = {"decode_only": median_seconds(decode_only, args.repeats)}
        for workers in args.workers:
            runs = iter(range(10**6))

            def score(workers=workers, runs=runs):
                out = tmp / f"w{workers}-{next(runs)}.jsonl"
                summary = score_dataset(scorer, inputs, out, progress=False, num_workers=workers)
                assert summary.scored == n, summary
            results[f"workers_{workers}"] = median_seconds(score, args.repeats)
    base = results.get("workers_0")
    rows = []
    for key, seconds in results.items():
        rows.append({"setting": key, "seconds": round(seconds, 3), "images_per_s": round(n / seconds, 1),
                     "vs_0_workers": round(base / seconds, 2) if base and key != "decode_only" else None})
    report = {
        "benchmark": "score_dataset images/s vs DataLoader workers",
        "data": f"{n} real road photos listed from {args.photos.relative_to(REPO) if args.photos.is_relative_to(REPO) else args.photos} (masks excluded)",
        "model": f"{args.arch}, random weights, all 12 prompts, batch {args.batch_size}, {args.threads} torch thread(s)",
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0],
                    "torch": torch.__version__},
        "repeats": args.repeats, "clock": "wall (median)", "rows": rows,
        "note": "measured on this machine; not the paper's numbers",
    }
    print(f"{report['data']}; {report['model']}; {os.cpu_count()} CPU cores")
    print(f"{'setting':<14} {'seconds':>8} {'images/s':>9} {'vs 0 workers':>13}")
    for r in rows:
        ratio = "" if r["vs_0_workers"] is None else f"{r['vs_0_workers']:.2f}x"
        print(f"{r['setting']:<14} {r['seconds']:>8.2f} {r['images_per_s']:>9.1f} {ratio:>13}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
