"""Do the degradation operators look like the real conditions? (docs/method.md, "Synthetic data")

    python eval/operator_realism.py --out eval/results/operator_realism

Applies each condition's operator (fog, night, dusk darkness, rain, snow, glare = illumination
over-exposure) at a few severities to clear-day real fixture photos (the held-out
``udacity_highway`` and ``cracks_potholes_br`` photos of ``--root``/split.json, loaded as the
demo's real-photo check loads them, at ``--max-side``) and compares them with the real ACDC
frames of the matching condition (``--acdc``, one folder per ACDC condition label; glare has
none, so it is compared with the clear photos). Statistics by region
(:mod:`cleanmap_train.evaluation.image_stats`): brightness and RMS contrast of the top / middle
/ bottom thirds, saturation, Canny edge density, Laplacian variance, the clipped share and the
share of flat blocks on the ground. Per operator and severity the table gives the mean over
photos, and for the real frames their mean and range; ``outside`` counts the statistics that
fall outside the real frames' range. A second table gives what each operator does to the paint: the
mean drop of the visibility measured at the photo's paint mask (``cleanmap_train.data.copy_labels``)
from the clear photo to its degraded copy, beside the same operator alone on synthetic scenes under its
condition's lighting. Writes ``OUT/operator_realism.json``, ``OUT/operator_realism.md``
and ``OUT/contact_sheet.png`` (clear photo, severities, real frames side by side) and prints the
table. The numbers describe 3 real frames per condition from one city (Zurich): a coarse check
of what an operator does to a whole image, not a fit.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: (row name, operator, options, real condition folder or None).
DEGRADATIONS = (
    ("fog", "fog", {}, "fog"),
    ("night", "night", {}, "night"),
    ("dusk", "illumination", {"mode": "darkness"}, "night"),
    ("rain", "rain", {}, "rain"),
    ("snow", "snow", {}, "snow"),
    ("glare", "illumination", {"mode": "over_exposure"}, None),
)
CLEAR_FOLDERS = ("udacity_highway", "cracks_potholes_br")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=Path("fixtures/real_images"), help="real photos and their split.json")
    p.add_argument("--acdc", type=Path, default=Path("fixtures/real_images/acdc_conditions"),
                   help="real frames, one folder per condition (fog, night, rain, snow)")
    p.add_argument("--out", type=Path, default=Path("eval/results/operator_realism"), help="output directory")
    p.add_argument("--photos-per-folder", type=int, default=3, help="clear photos from each clear-day folder")
    p.add_argument("--severities", type=int, nargs="+", default=[3, 6, 9], help="severities applied (1..10)")
    p.add_argument("--max-side", type=int, default=640, help="longest side of the photos before degrading")
    p.add_argument("--seed", type=int, default=0, help="seed of the operators' random draws")
    return p.parse_args(argv)


def clear_frames(root: Path, per_folder: int, max_side: int) -> list:
    from cleanmap_train.data.real_split import heldout_photos
    from cleanmap_train.demo.real_photos import photo_frame

    photos = heldout_photos(root)
    chosen = []
    for folder in CLEAR_FOLDERS:
        mine = [p for p in photos if p.folder == folder]
        chosen += [mine[k * len(mine) // per_folder] for k in range(min(per_folder, len(mine)))]
    return [(p.id, photo_frame(p, max_side)) for p in chosen]


def real_frames(acdc: Path) -> dict[str, list]:
    import numpy as np

    from cleanmap_train.data.images import load_image

    out = {}
    for d in sorted(p for p in acdc.iterdir() if p.is_dir()):
        out[d.name] = [(f.name, np.asarray(load_image(f))) for f in sorted(d.glob("*.jpg"))]
    return out


def degrade_all(frames, severities, seed):
    import numpy as np

    from cleanmap_train.data.degrade import apply_operator

    out = {}
    for name, op, options, _ in DEGRADATIONS:
        for s in severities:
            out[name, s] = [apply_operator(f, op, s, np.random.default_rng([seed, i, s]), **options).image
                            for i, (_, f) in enumerate(frames)]
    return out


def measured_drop(clear, degraded, severities, seed: int, n_scenes: int = 12) -> dict:
    """Per degradation and severity: the measured visibility's drop on the clear photos with a paint
    mask (``real``) and on ``n_scenes`` synthetic scenes (``synthetic``), as ``severity_effect`` tables."""
    from cleanmap_train.data.copy_labels import measured_labels, severity_effect, synthetic_severity_effect

    masked = [i for i, (_, f) in enumerate(clear) if f.lane_mask is not None]
    photo = measured_labels((str(i), clear[i][1].image, clear[i][1].lane_mask) for i in masked)
    rows = [(name, s, photo[str(i)], measured_labels([("c", degraded[name, s][i], clear[i][1].lane_mask)])["c"])
            for name, *_ in DEGRADATIONS for s in severities for i in masked]
    synthetic = synthetic_severity_effect({name: (op, options) for name, op, options, _ in DEGRADATIONS}, severities,
                                          n_scenes=n_scenes, seed=seed)
    return {"n_photos": len(masked), "n_scenes": n_scenes, "real": severity_effect(rows), "synthetic": synthetic}


def measured_markdown(m: dict) -> list[str]:
    sevs = sorted({s for by in m["real"].values() for s in by}, key=int)
    lines = ["## What each operator does to the paint", "",
             f"Mean drop of the visibility measured at the paint mask from the clear photo to its copy ({m['n_photos']} "
             f"photos with a mask) / the same operator alone on {m['n_scenes']} synthetic scenes under its "
             "condition's lighting; in brackets the share lowered by 2 points or more.", "",
             "| degradation | " + " | ".join(f"severity {s}" for s in sevs) + " |", "|---|" + "---|" * len(sevs)]
    for name, by in m["real"].items():
        cells = []
        for s in sevs:
            r, y = by.get(s), m["synthetic"].get(name, {}).get(s)
            cells.append(" / ".join("-" if c is None else f"{c['mean_drop']:.1f} ({100 * c['share_lowered']:.0f}%)"
                                    for c in (r, y)))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines + [""]


def build_report(clear, degraded, real, severities) -> dict:
    from cleanmap_train.evaluation.image_stats import STAT_KEYS, image_stats, summarise

    clear_sum = summarise([image_stats(f.image) for _, f in clear])
    real_sum = {c: summarise([image_stats(im) for _, im in frames]) for c, frames in real.items()}
    rows = []
    for name, op, options, cond in DEGRADATIONS:
        ref = real_sum.get(cond) if cond else clear_sum
        for s in severities:
            summ = summarise([image_stats(im) for im in degraded[name, s]])
            outside = [k for k in STAT_KEYS if not ref[k]["min"] - 1e-9 <= summ[k]["mean"] <= ref[k]["max"] + 1e-9] \
                if cond else None
            rows.append({"degradation": name, "operator": op, "options": options, "severity": s,
                         "reference": cond or "clear", "stats": {k: summ[k]["mean"] for k in STAT_KEYS},
                         "outside_real_range": outside})
    return {"clear_photos": [pid for pid, _ in clear], "severities": list(severities),
            "stat_keys": list(STAT_KEYS), "clear": clear_sum, "real": real_sum,
            "real_frames": {c: [n for n, _ in fr] for c, fr in real.items()}, "rows": rows}


_SHORT = {"brightness_top": "bright top", "brightness_mid": "bright mid", "brightness_bottom": "bright bot",
          "contrast_top": "contr top", "contrast_mid": "contr mid", "contrast_bottom": "contr bot",
          "saturation": "satur", "edge_density": "edges", "laplacian_var": "lap var", "clipped": "clipped",
          "flat_blocks": "flat"}


def _fmt(k: str, v: float) -> str:
    return f"{v:.0f}" if k == "laplacian_var" else f"{v:.3f}"


def table_markdown(rep: dict) -> str:
    keys = rep["stat_keys"]
    head = "| degradation | sev | " + " | ".join(_SHORT[k] for k in keys) + " | outside |"
    lines = [head, "|" + "---|" * (len(keys) + 3)]

    def ref_line(label, summ):
        cells = [f"{_fmt(k, summ[k]['mean'])} [{_fmt(k, summ[k]['min'])}, {_fmt(k, summ[k]['max'])}]" for k in keys]
        return f"| {label} | | " + " | ".join(cells) + " | |"

    lines.append(ref_line("clear photos", rep["clear"]))
    shown = set()
    for r in rep["rows"]:
        ref = r["reference"]
        if ref != "clear" and ref not in shown and ref in rep["real"]:
            lines.append(ref_line(f"**real {ref}**", rep["real"][ref]))
            shown.add(ref)
        out = "-" if r["outside_real_range"] is None else str(len(r["outside_real_range"]))
        lines.append(f"| {r['degradation']} | {r['severity']} | "
                     + " | ".join(_fmt(k, r["stats"][k]) for k in keys) + f" | {out} |")
    return "\n".join(lines)


def report_markdown(rep: dict) -> str:
    return "\n".join([
        "# Operators against real frames",
        "",
        f"Clear photos: {', '.join(rep['clear_photos'])}. Real frames: ACDC, 3 per condition "
        "(`fixtures/real_images/acdc_conditions`). Statistics at 480 px wide "
        "(`cleanmap_train.evaluation.image_stats`): mean luma and RMS contrast of the top / middle / bottom "
        "thirds, mean HSV saturation, Canny edge share, Laplacian variance, clipped share (luma >= 250), "
        "share of flat 16x16 blocks on the lower two thirds. Reference rows: mean [min, max]; operator rows: "
        "mean over the clear photos; `outside`: statistics outside the real frames' range (glare has no real "
        "reference here and is shown against the clear photos).",
        "",
        table_markdown(rep),
        "",
        *(measured_markdown(rep["measured"]) if "measured" in rep else []),
    ])


def contact_sheet(clear, degraded, real, severities, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cleanmap_train.atomic import save_figure

    picks = [0, len(clear) - 1]  # one photo of each clear-day folder
    rows = [(name, cond, i) for name, _, _, cond in DEGRADATIONS for i in picks]
    n_real = max(len(v) for v in real.values())
    cols = 1 + len(severities) + n_real
    fig, axes = plt.subplots(len(rows), cols, figsize=(2.2 * cols, 1.45 * len(rows)), squeeze=False)
    for r, (name, cond, i) in enumerate(rows):
        cells = [("clear", clear[i][1].image)] + [(f"{name} {s}", degraded[name, s][i]) for s in severities]
        cells += [(f"real {cond}", im) for _, im in real.get(cond, [])] if cond else []
        for c in range(cols):
            ax = axes[r, c]
            ax.axis("off")
            if c < len(cells):
                ax.imshow(cells[c][1])
                ax.set_title(cells[c][0], fontsize=7, pad=2)
    fig.tight_layout(pad=0.3)
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    from cleanmap_train.atomic import write_json, write_text

    for s in args.severities:
        if not 1 <= s <= 10:
            print(f"error: --severities: {s} outside 1..10", file=sys.stderr)
            return 2
    clear = clear_frames(args.root, args.photos_per_folder, args.max_side)
    real = real_frames(args.acdc)
    degraded = degrade_all(clear, args.severities, args.seed)
    rep = build_report(clear, degraded, real, args.severities)
    rep["measured"] = measured_drop(clear, degraded, args.severities, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "operator_realism.json", rep)
    md = report_markdown(rep)
    write_text(args.out / "operator_realism.md", md)
    contact_sheet(clear, degraded, real, args.severities, args.out / "contact_sheet.png")
    print(table_markdown(rep))
    print("\n".join(measured_markdown(rep["measured"])))
    print(f"wrote {args.out}/operator_realism.json, .md and contact_sheet.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
