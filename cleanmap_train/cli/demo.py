"""``cleanmap demo``: the whole method on the embedded default, on a CPU.

Stage 1 (always): the confidence math on the paper's Table 1 examples.
"""

from __future__ import annotations

from pathlib import Path

from .. import confidence as conf
from ..paper_reference import TABLE1_EXAMPLES


def table1_rows() -> list[dict]:
    rows = []
    for ex in TABLE1_EXAMPLES:
        out = conf.confidence_scores(ex["scores"])
        rows.append({"name": ex["name"], "scores": ex["scores"], "penalty": float(out["penalty"]),
                     "gcs": float(out["gcs"]), "dpcs": float(out["dpcs"]),
                     "paper_gcs": ex.get("gcs"), "paper_dpcs": ex.get("dpcs"), "note": ex.get("note", "")})
    return rows


def table1_markdown(rows: list[dict]) -> str:
    def fmt(x):
        return "-" if x is None else f"{x:g}"
    lines = ["| example | factor scores | P | GCS | DPCS | paper GCS | paper DPCS | note |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s = ", ".join(f"{k}={v}" for k, v in r["scores"].items())
        lines.append(f"| {r['name']} | {s} | {r['penalty']:.2f} | {r['gcs']:.2f} | {r['dpcs']:.2f} | "
                     f"{fmt(r['paper_gcs'])} | {fmt(r['paper_dpcs'])} | {r['note']} |")
    return "\n".join(lines)


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole method on the embedded default (CPU)")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output directory")
    p.add_argument("--force", action="store_true", help="redo stages whose outputs exist")
    p.set_defaults(func=run)


def run(args) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    print("== stage 1: confidence math on the paper's Table 1 examples (SPEC section 5)")
    table = table1_markdown(table1_rows())
    print(table)
    (args.out / "table1.md").write_text(
        "# Paper Table 1 examples recomputed\n\nInputs are the paper's printed factor scores; "
        "GCS/DPCS are computed by `cleanmap_train.confidence`.\n\n" + table + "\n")
    return 0
