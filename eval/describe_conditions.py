"""Do the scorer's generated scene descriptions name the image's capture condition?

    python eval/describe_conditions.py --model runs/smollm2_cpu/final --data runs/demo/data/heldout \
        --n 200 --out eval/results/describe_conditions

Generates the scene-description prompt's answer (greedy, docs/method.md, "Task prompts", prompt 1)
for the first ``--n`` images of a labelled ``save_to_disk`` folder with a ``condition`` column
(the demo's held-out synthetic set: a generator seed no training used) and counts how often the
text names the image's condition (clear day, glare, dusk, night, rain, snow, fog, sandstorm) and
no other, per condition, beside the share of the most common condition. Prints the table and a
few descriptions; writes ``OUT/report.json`` and ``OUT/report.md``. Synthetic images and the
generator's own labels, not the paper's data.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, required=True, help="a trained or exported MLLM directory")
    p.add_argument("--data", type=Path, required=True, help="labelled save_to_disk folder with a condition column")
    p.add_argument("--n", type=int, default=200, help="images (the first N rows; default 200)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--max-new-tokens", type=int, default=72)
    p.add_argument("--examples", type=int, default=4, help="descriptions printed and kept in the report")
    p.add_argument("--out", type=Path, default=Path("eval/results/describe_conditions"))
    args = p.parse_args(argv)
    if args.n < 1 or args.batch_size < 1 or args.max_new_tokens < 1:
        p.error("--n, --batch-size and --max-new-tokens must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    import datasets
    import torch

    from cleanmap_train import atomic
    from cleanmap_train.data.describe import named_conditions
    from cleanmap_train.evaluation.descriptions import description_report, description_table
    from cleanmap_train.model import CleanMapModel
    from cleanmap_train.scoring.describe import generate_answers

    data = datasets.load_from_disk(str(args.data))
    if "condition" not in data.column_names:
        raise SystemExit(f"{args.data}: no 'condition' column (a synthetic set from cleanmap data synth has one)")
    rows = data.select(range(min(args.n, len(data))))
    model = CleanMapModel.from_pretrained(args.model)
    texts = []
    for start in range(0, len(rows), args.batch_size):
        chunk = rows[start:start + args.batch_size]
        px = model.pixel_values([im.convert("RGB") for im in chunk["image"]])
        texts += generate_answers(model, px, max_new_tokens=args.max_new_tokens)
        print(f"  {len(texts)}/{len(rows)} described", file=sys.stderr)
    conditions = list(rows["condition"])
    report = description_report(conditions, [named_conditions(t) for t in texts])
    report.update(data=f"{args.data} (first {len(rows)} rows; synthetic, the generator's condition labels)",
                  model=str(args.model), torch_threads=torch.get_num_threads(),
                  examples=[{"id": i, "condition": c, "description": t}
                            for i, c, t in list(zip(rows["id"], conditions, texts, strict=True))[:args.examples]])
    table = description_table(report)
    md = [f"# Scene descriptions: is the condition named?\n\nData: {report['data']}. Model: {args.model}.\n", table,
          "\nExamples:\n"] + [f"- {e['id']} ({e['condition']}): {e['description']}" for e in report["examples"]]
    args.out.mkdir(parents=True, exist_ok=True)
    atomic.write_json(args.out / "report.json", report)
    atomic.write_text(args.out / "report.md", "\n".join(md) + "\n")
    print("\n".join(md))
    print(f"\nwrote {args.out}/report.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
