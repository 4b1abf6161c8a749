"""How often generated scene descriptions name an image's capture condition (docs/method.md, "Task prompts", prompt 1).

Input: per image, the label's condition (the generator's ``condition`` column) and the conditions a
description names (:func:`cleanmap_train.data.describe.named_conditions`). A description *names the
right condition* when it names the label's and no other; *names none* when it names none. The
share right is reported overall and per condition, with the share of the most common condition
beside it (what always writing that one condition would score).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence


def description_report(conditions: Sequence[str], named: Sequence[Sequence[str]]) -> dict:
    """``conditions[i]``: image i's condition; ``named[i]``: the conditions its description names."""
    if len(conditions) != len(named):
        raise ValueError(f"{len(conditions)} conditions but {len(named)} descriptions")
    right = [list(n) == [c] for c, n in zip(conditions, named, strict=True)]
    per = {}
    for cond in sorted(set(conditions)):
        idx = [i for i, c in enumerate(conditions) if c == cond]
        per[cond] = {"n": len(idx), "right": sum(right[i] for i in idx) / len(idx),
                     "named": dict(Counter("+".join(named[i]) or "none" for i in idx).most_common())}
    n = len(conditions)
    majority = Counter(conditions).most_common(1)[0] if n else (None, 0)
    return {"n": n, "right": sum(right) / n if n else None,
            "names_none": sum(not x for x in named) / n if n else None,
            "majority_condition": majority[0], "majority_share": majority[1] / n if n else None,
            "per_condition": per}


def description_table(report: dict) -> str:
    """Markdown: per condition, images and the share whose description names it (and only it)."""
    lines = ["| condition | images | named right | what the descriptions named |", "|---|---|---|---|"]
    for cond, r in report["per_condition"].items():
        named = ", ".join(f"{k} {v}" for k, v in r["named"].items())
        lines.append(f"| {cond} | {r['n']} | {100 * r['right']:.0f}% | {named} |")
    lines.append(f"| all | {report['n']} | {100 * (report['right'] or 0):.0f}% | majority condition "
                 f"{report['majority_condition']}: {100 * (report['majority_share'] or 0):.0f}% of images |")
    return "\n".join(lines)
