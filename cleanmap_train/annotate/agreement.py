"""How far the raters agree: Krippendorff's alpha per factor (Krippendorff, "Computing
Krippendorff's Alpha-Reliability", 2011), computed by the ``krippendorff`` package.

The reliability data of a factor is a raters x images matrix of the stored scores (NaN where a
rater did not rate an image); the factor scores are on an interval scale 0..10 (``interval``
alpha), the lane clarity is nominal (``clear`` / ``unclear``). Alpha is 1 for perfect agreement, 0
for agreement at chance, negative for systematic disagreement; it is ``None`` (with the reason)
when no image has two ratings of the factor or every rating has the same value (no variation, so
alpha is undefined).
"""

from __future__ import annotations

import numpy as np

from ..factors import FACTOR_KEYS
from .config import LANE_CLARITY, LANE_CLARITY_ANSWERS


def alpha(reliability: np.ndarray, level: str = "interval") -> tuple[float | None, str | None]:
    """``(alpha, None)`` of a raters x units matrix (NaN: not rated), or ``(None, reason)``."""
    import krippendorff

    data = np.asarray(reliability, dtype=np.float64)
    pairable = int((np.sum(~np.isnan(data), axis=0) >= 2).sum()) if data.size else 0
    if pairable == 0:
        return None, "no image has two ratings"
    values = data[:, np.sum(~np.isnan(data), axis=0) >= 2]
    if np.unique(values[~np.isnan(values)]).size < 2:
        return None, "every rating has the same value"
    return float(krippendorff.alpha(reliability_data=data, level_of_measurement=level)), None


def rater_agreement(rows: list[dict], provenance: list[dict]) -> dict:
    """The agreement report of fleet rows (``ratings.jsonl``) and their provenance: the number of
    raters, images and images rated by two or more, and per factor (and the lane clarity) alpha,
    the images it pairs and the ratings it reads."""
    by_id = {p["id"]: p for p in provenance}
    raters = sorted({p["rater"] for p in provenance})
    images = sorted({p["image_id"] for p in provenance})
    r_index, i_index = {r: k for k, r in enumerate(raters)}, {i: k for k, i in enumerate(images)}
    per_image: dict[str, set] = {}
    for p in provenance:
        per_image.setdefault(p["image_id"], set()).add(p["rater"])
    factors = {}
    columns = [*(k for k in FACTOR_KEYS if any(r.get(k) is not None for r in rows)), LANE_CLARITY]
    for key in columns:
        data = np.full((len(raters), len(images)), np.nan)
        for row in rows:
            p = by_id[row["id"]]
            value = p.get(LANE_CLARITY) if key == LANE_CLARITY else row.get(key)
            if value is not None:
                coded = LANE_CLARITY_ANSWERS.index(value) if key == LANE_CLARITY else value
                data[r_index[p["rater"]], i_index[p["image_id"]]] = coded
        level = "nominal" if key == LANE_CLARITY else "interval"
        a, reason = alpha(data, level)
        rated = np.sum(~np.isnan(data), axis=0)
        factors[key] = {"alpha": None if a is None else round(a, 6), "level": level,
                        "images_paired": int((rated >= 2).sum()), "ratings": int(rated.sum()),
                        **({"undefined": reason} if reason else {})}
    return {"measure": "Krippendorff's alpha", "raters": raters, "images": len(images),
            "images_with_two_or_more_raters": sum(len(v) >= 2 for v in per_image.values()),
            "ratings": len(rows), "factors": factors}


def agreement_table(report: dict) -> str:
    """The agreement report as a Markdown table."""
    lines = [f"raters: {len(report['raters'])}; images: {report['images']} "
             f"({report['images_with_two_or_more_raters']} rated by two or more); ratings: {report['ratings']}",
             "", "| factor | Krippendorff's alpha | level | images paired | ratings |", "|---|---|---|---|---|"]
    for key, f in report["factors"].items():
        shown = f"{f['alpha']:.3f}" if f["alpha"] is not None else f"- ({f['undefined']})"
        lines.append(f"| {key} | {shown} | {f['level']} | {f['images_paired']} | {f['ratings']} |")
    return "\n".join(lines)
