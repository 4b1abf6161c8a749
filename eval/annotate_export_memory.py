"""Memory of reading a large Label Studio export: ``cleanmap annotate import``'s streaming reader
(:func:`cleanmap_train.annotate.export.read_export`) beside loading the same file whole with
``json.load``.

    .venv/bin/python eval/annotate_export_memory.py [--mb 100] [--raters 3]

Writes a full-form JSON export of about ``--mb`` MB (tasks as Label Studio writes them: the
task's data, each rater's annotation with its result and the prediction it started from, a long
description), then reads it in a fresh process each way and reports the peak resident memory
(``ru_maxrss``) above the interpreter's baseline, the time and what was read. Prints a table and
writes eval/results/annotate_export_memory.json. The export is generated, not a team's.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"

PROBE = r"""
import json, resource, sys, time
from pathlib import Path
path, how = Path(sys.argv[1]), sys.argv[2]
import cleanmap_train.annotate.export as ex  # imported before the baseline either way
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
if how == "stream":
    out = ex.read_export(path, max_bytes=2**31)
    n = len(out.annotations)
else:
    with path.open("rb") as fh:
        data = json.load(fh)
    n = sum(len(t["annotations"]) for t in data)
dt = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"annotations": n, "seconds": dt, "peak_mb": (peak - base) / 1024}))
"""


def answers(i: int, r: int) -> list[dict]:
    vals = {"blur_day": (i + r) % 11, "illumination": (2 * i) % 11, "degradation": (3 * i + r) % 11,
            "occlusion": i % 4, "visibility": (10 - i - r) % 11}
    out = [{"id": f"r{k}", "from_name": k, "to_name": "image", "type": "number", "value": {"number": v},
            "origin": "manual"} for k, v in vals.items()]
    out.append({"id": "rc", "from_name": "lane_clarity", "to_name": "image", "type": "choices",
                "value": {"choices": ["clear" if vals["visibility"] >= 5 else "unclear"]}})
    out.append({"id": "rd", "from_name": "description", "to_name": "image", "type": "textarea",
                "value": {"text": [f"image {i}, rater {r}: " + "wet road, worn paint, glare on the left. " * 8]}})
    return out


def write_export(path: Path, mb: float, raters: int) -> int:
    """A full-form export of about ``mb`` MB; returns its number of tasks."""
    target, n = mb * 2**20, 0
    with path.open("w", encoding="utf-8") as fh:
        fh.write("[")
        while fh.tell() < target:
            anns = [{"id": n * raters + r, "completed_by": r + 1, "result": answers(n, r), "was_cancelled": False,
                     "created_at": "2026-12-25T10:00:00Z", "updated_at": "2026-12-25T10:00:00Z", "lead_time": 9.5,
                     "prediction": {"id": n, "model_version": "m", "result": answers(n, 0)[:6]}}
                    for r in range(raters)]
            task = {"id": n, "data": {"image": f"/data/local-files/?d=img/{n}.png", "path": f"img/{n}.png",
                                      "score_id": f"img/{n}.png", "uncertainty": 0.5},
                    "annotations": anns, "predictions": [n], "drafts": [], "meta": {}}
            fh.write(("," if n else "") + json.dumps(task))
            n += 1
        fh.write("]")
    return n


def measure(path: Path, how: str) -> dict:
    r = subprocess.run([sys.executable, "-c", PROBE, str(path), how], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mb", type=float, default=100.0, help="export size in MB (default 100)")
    p.add_argument("--raters", type=int, default=3, help="annotations per task (default 3)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "export.json"
        tasks = write_export(path, args.mb, args.raters)
        size_mb = path.stat().st_size / 2**20
        rows = {how: measure(path, how) for how in ("stream", "json.load")}
    print(f"export: {size_mb:.1f} MB, {tasks:,} tasks, {tasks * args.raters:,} annotations")
    print("| reader | peak RSS above baseline (MB) | time (s) | annotations |")
    print("|---|---|---|---|")
    names = {"stream": "read_export (ijson stream)", "json.load": "json.load (whole file)"}
    for how, r in rows.items():
        print(f"| {names[how]} | {r['peak_mb']:.0f} | {r['seconds']:.1f} | {r['annotations']:,} |")
    RESULTS.mkdir(exist_ok=True)
    out = {"export_mb": round(size_mb, 1), "tasks": tasks, "raters": args.raters, "readers": rows,
           "machine": {"python": platform.python_version(), "processor": platform.machine()}}
    (RESULTS / "annotate_export_memory.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {RESULTS / 'annotate_export_memory.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
