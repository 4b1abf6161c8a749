"""The demo's real-photo report: the trained scorer on held-out real road photos, as they are and
degraded at moderate and heavy severities (CleanMAP, CVPR-W 2025: the lane-visibility score S_L
and DPCS of real fleet photos; data_cards/real_fixtures.md for the photos).

Only the held-out side of the fixed split (``split.json``, :mod:`cleanmap_train.data.real_split`)
is used, so a recipe that trains on the training side never saw these photos. Each photo is
resized to ``max_side`` and scored as it is ("clear": daytime, no weather); degraded copies are
made from the same pixels with the data package's operators
(:func:`cleanmap_train.data.synth.apply_steps` over :data:`cleanmap_train.data.degrade.OPERATORS`: night, rain, fog, glare = illumination
``over_exposure``, snow) at the severities of :class:`~.config.RealPhotoSettings`. The report
counts how often a clear photo's visibility ranks above a degraded photo's
(:mod:`.real_ordering`), per severity and degradation, for the row's S_L and for E[S] of the
visibility prompt, and (:mod:`.real_checks`) against the visibility measured at each photo's paint
mask: the pairs ordered as that label orders them, what each severity does to the paint, the ranking
against generic peers and the counterfactual edits. Writes ``real_photos/{clear,degraded,counterfactual}/...png``,
``scores/real.jsonl``, ``scores/real_degraded.jsonl``, ``scores/real_counterfactual.jsonl``,
``real_photos/report.json`` / ``report.md``, ``real_photos/photos.png`` (every photo beside its scores)
and ``real_photos/examples.png``.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from ..data.conditions import Step
from ..data.degrade import OPERATORS
from ..data.frame import Frame
from ..data.images import load_image
from ..data.photos import RESIZED_PAINT_COVERAGE, photo_paint
from ..data.real_split import RealPhoto, heldout_photos
from ..data.synth import apply_steps
from ..jsonl import read_jsonl
from ..streams import stream
from .config import RealPhotoSettings, resolve_path
from .real_checks import checks_markdown, input_size, measured_checks, measured_summary
from .real_ordering import MEASURES, Copy, ordering_report, row_measures
from .runner import StageContext
from .scorer import open_scorer

REAL_SCORES, DEGRADED_SCORES = "scores/real.jsonl", "scores/real_degraded.jsonl"
COUNTERFACTUAL_SCORES = "scores/real_counterfactual.jsonl"
REPORT_DIR = "real_photos"
#: The random-stream purpose of the report's degraded copies (:data:`cleanmap_train.streams.PURPOSES`).
REPORT_STREAM = "real_photo_report"
#: The goal: at least this share of (clear, degraded) pairs ordered.
ORDER_TARGET = 0.9
#: The moderate severities (what a fleet mostly sees), also pooled on their own.
MODERATE = (3, 6)
MEASURE_NAMES = {"s_l": "S_L (the row's visibility)", "expected_visibility": "E[S] of the visibility prompt"}


def check_degradations(degradations: Mapping[str, Mapping[str, str]]) -> dict[str, tuple[str, dict]]:
    """``{name: (operator, options)}``; an unknown operator or an option the operator does not
    take raises ``ValueError`` naming the setting."""
    out = {}
    for name, spec in degradations.items():
        op = spec.get("operator")
        if op not in OPERATORS:
            raise ValueError(f"real.degradations.{name}: unknown degradation operator {op!r}; "
                             f"known: {', '.join(OPERATORS)}")
        options = {k: v for k, v in spec.items() if k != "operator"}
        takes = {p.name for p in inspect.signature(OPERATORS[op].fn).parameters.values()
                 if p.kind is inspect.Parameter.KEYWORD_ONLY}
        extra = sorted(set(options) - takes)
        if extra:
            raise ValueError(f"real.degradations.{name}: operator {op} takes no option(s) {extra} "
                             f"(it takes {sorted(takes) or 'none'})")
        out[name] = (op, options)
    return out


def select_photos(photos: Sequence[RealPhoto], max_photos: int | None) -> list[RealPhoto]:
    """All photos, or ``max_photos`` of them spread over the cameras: each fixture folder gets one
    (while there are enough), the rest go to the folders in proportion to their size (largest
    remainder), and each folder's share is evenly spaced in split order. Returned in split order."""
    if max_photos is None or max_photos >= len(photos):
        return list(photos)
    folders: dict[str, list[int]] = {}
    for i, p in enumerate(photos):
        folders.setdefault(p.folder, []).append(i)
    names = sorted(folders, key=lambda f: -len(folders[f]))  # the largest folders first on ties
    take = dict.fromkeys(names, 0)
    for f in names[:max_photos]:
        take[f] = 1
    left = max_photos - sum(take.values())
    if left > 0:
        spare = {f: len(folders[f]) - take[f] for f in names}
        quota = {f: left * spare[f] / sum(spare.values()) for f in names}
        for f in names:
            take[f] += int(quota[f])
        for f in sorted(names, key=lambda f: -(quota[f] - int(quota[f])))[:max_photos - sum(take.values())]:
            take[f] += 1
    chosen = [idx[k * len(idx) // take[f]] for f, idx in folders.items() for k in range(take[f])]
    return [photos[i] for i in sorted(chosen)]


def photo_frame(photo: RealPhoto, max_side: int) -> Frame:
    """The photo shrunk to ``max_side`` as a Frame; its paint mask (found at full resolution)
    comes along when it has a mask, so the operators place the horizon from it."""
    image = np.asarray(load_image(photo.image))
    paint = photo_paint(photo.pair, image) if photo.pair is not None else None
    h, w = image.shape[:2]
    if max(h, w) > max_side:
        scale = max_side / max(h, w)
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        if paint is not None:
            paint = cv2.resize(paint.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= RESIZED_PAINT_COVERAGE
    return Frame(image=image, lane_mask=paint if paint is not None and paint.any() else None)


def copy_plan(n_photos: int, names: Sequence[str], severities: Sequence[int], copies: int) -> list[tuple]:
    """``(photo index, degradation index, copy index, severity)`` for every copy: copy ``c`` of
    photo ``i`` under degradation ``j`` uses ``severities[(i + j + c) % len(severities)]``."""
    k = len(severities)
    return [(i, j, c, int(severities[(i + j + c) % k]))
            for i in range(n_photos) for j in range(len(names)) for c in range(copies)]


def _file_name(photo_id: str) -> str:
    return Path(photo_id).with_suffix(".png").as_posix().replace("/", "__")


def make_images(settings: RealPhotoSettings, photos: Sequence[RealPhoto], out_dir: Path,
                frames: Sequence[Frame] | None = None) -> tuple[dict[str, Path], list[Copy], dict[str, Path]]:
    """Write each photo at ``max_side`` (``clear/``) and its degraded copies (``degraded/<name>/s<sev>/``)
    as PNG. Returns (photo id -> clear PNG, the copies, copy id -> PNG); copy ``c`` of photo ``i``
    under degradation ``j`` draws from the stream ``(seed, "real_photo_report", i, j, c)``
    (:mod:`cleanmap_train.streams`: never the draws of a training image). ``frames``: the photos'
    :func:`photo_frame` where the caller has them already."""
    specs = check_degradations(settings.degradations)
    names = list(specs)
    plan = copy_plan(len(photos), names, settings.severities, settings.copies_per_degradation)
    frames = list(frames) if frames is not None else [photo_frame(p, settings.max_side) for p in photos]
    clear = {}
    for p, f in zip(photos, frames, strict=True):
        target = out_dir / "clear" / _file_name(p.id)
        target.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(f.image).save(target, compress_level=1)
        clear[p.id] = target
    copies, paths = [], {}
    for i, j, c, sev in plan:
        name, (op, options) = names[j], specs[names[j]]
        photo = photos[i]
        degraded, _ = apply_steps(frames[i], (Step(op, sev, options),), [stream(settings.seed, REPORT_STREAM, i, j, c)])
        image = degraded.image
        target = out_dir / "degraded" / name / f"s{sev}" / _file_name(photo.id)
        target.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(image).save(target, compress_level=1)
        copy = Copy(f"{name}/s{sev}/{photo.id}", photo.id, name, sev)
        copies.append(copy)
        paths[copy.id] = target
    return clear, copies, paths


def _mean(values) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def folder_means(photos: Sequence[RealPhoto], rows: Mapping[str, dict]) -> dict[str, dict]:
    """Per fixture folder: photos, mean S_L, mean DPCS, mean C_L of the photos as they are."""
    groups: dict[str, list[dict]] = {}
    for p in photos:
        groups.setdefault(p.folder, []).append(rows[p.id])
    return {g: {"n": len(v), "mean_visibility": _mean(r["visibility"] for r in v),
                "mean_dpcs": _mean(r["dpcs"] for r in v), "mean_c_l": _mean(r["c_l"] for r in v)}
            for g, v in sorted(groups.items())}


def compare_means(clear_rows: Mapping[str, dict], copy_rows: Mapping[str, dict], copies: Sequence[Copy]) -> dict:
    """Mean S_L and DPCS of the clear photos and of each degradation's copies, and the same-photo
    S_L pairs (the clear photo higher / tied), as the demo README's real-photo table reads them."""
    out = {"n_photos": len(clear_rows),
           "original": {"mean_visibility": _mean(r["visibility"] for r in clear_rows.values()),
                        "mean_dpcs": _mean(r["dpcs"] for r in clear_rows.values())}, "degraded": {}}
    for name in dict.fromkeys(c.degradation for c in copies):
        mine = [c for c in copies if c.degradation == name]
        out["degraded"][name] = {
            "n": len(mine), "mean_visibility": _mean(copy_rows[c.id]["visibility"] for c in mine),
            "mean_dpcs": _mean(copy_rows[c.id]["dpcs"] for c in mine),
            "visibility_higher_original": sum(clear_rows[c.photo]["visibility"] > copy_rows[c.id]["visibility"]
                                              for c in mine),
            "dpcs_higher_original": sum(clear_rows[c.photo]["dpcs"] > copy_rows[c.id]["dpcs"] for c in mine)}
    out["all_degraded"] = {"n": len(copies), "mean_visibility": _mean(copy_rows[c.id]["visibility"] for c in copies),
                           "mean_dpcs": _mean(copy_rows[c.id]["dpcs"] for c in copies)}
    ov, dv = out["original"]["mean_visibility"], out["all_degraded"]["mean_visibility"]
    out["original_higher_mean_visibility"] = bool(ov is not None and dv is not None and ov > dv)
    out["pairs_visibility_original_higher"] = sum(clear_rows[c.photo]["visibility"] > copy_rows[c.id]["visibility"]
                                                  for c in copies)
    out["pairs_visibility_tied"] = sum(clear_rows[c.photo]["visibility"] == copy_rows[c.id]["visibility"]
                                       for c in copies)
    out["n_pairs"] = len(copies)
    return out


def orderings(clear_rows: Mapping[str, dict], copy_rows: Mapping[str, dict], copies: Sequence[Copy]) -> dict:
    """:func:`~.real_ordering.ordering_report` for each measure of :data:`MEASURES` present in every
    row, plus ``"moderate"``: the cell of the copies at severities within :data:`MODERATE` (None if none)."""
    clear_m = {k: row_measures(r) for k, r in clear_rows.items()}
    copy_m = {k: row_measures(r) for k, r in copy_rows.items()}
    out = {}
    for m in MEASURES:
        if all(v[m] is not None for v in (*clear_m.values(), *copy_m.values())):
            clear, degraded = {k: v[m] for k, v in clear_m.items()}, {k: v[m] for k, v in copy_m.items()}
            out[m] = ordering_report(clear, degraded, copies)
            moderate = [c for c in copies if MODERATE[0] <= c.severity <= MODERATE[1]]
            out[m]["moderate"] = ordering_report(clear, degraded, moderate)["overall"] if moderate else None
    return out


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _order_table(rep: dict, names: list[str], key: str) -> list[str]:
    lines = ["| severity | " + " | ".join(names) + " | all |", "|---|" + "---|" * (len(names) + 1)]
    for sev, cell in rep["by_severity"].items():
        vals = [cell["by_degradation"][n][key] if n in cell["by_degradation"] else None for n in names]
        lines.append(f"| {sev} | " + " | ".join(
            "-" if v is None else f"{_pct(v['share_ordered'])} ({v['n_pairs']})" for v in vals)
            + f" | **{_pct(cell['overall'][key]['share_ordered'])}** ({cell['overall'][key]['n_pairs']}) |")
    by = [rep["by_degradation"][n][key] for n in names]
    lines.append("| all | " + " | ".join(f"{_pct(v['share_ordered'])} ({v['n_pairs']})" for v in by)
                 + f" | **{_pct(rep['overall'][key]['share_ordered'])}** ({rep['overall'][key]['n_pairs']}) |")
    return lines


def report_markdown(rep: dict) -> str:
    """``report.md`` of a report dict (what :func:`stage_real_photos` writes to report.json)."""
    def f(x):
        return "-" if x is None else f"{x:.2f}"

    names = list(rep["degradations"])
    lines = ["# The trained scorer on held-out real photos", "", f"**Data:** {rep['data']}", "",
             f"Scorer: S_L route `{rep['scorer']['visibility_route']}`, C_L logit "
             f"`{rep['scorer']['lane_clarity_logit']}`. Degradations: "
             + "; ".join(f"{n} = `{s['operator']}`" + "".join(f" {k}={v}" for k, v in s.items() if k != "operator")
                         for n, s in rep["degradations"].items())
             + f"; severities {rep['severities']}, {rep['copies_per_degradation']} cop"
             + ("y" if rep["copies_per_degradation"] == 1 else "ies")
             + " per photo and degradation (severities rotate over the photos).", "",
             "## Photos as they are (mean per folder)", "",
             "| folder | photos | mean S_L | mean DPCS | mean C_L |", "|---|---|---|---|---|"]
    for g, v in rep["folders"].items():
        lines.append(f"| {g} | {v['n']} | {f(v['mean_visibility'])} | {f(v['mean_dpcs'])} | {f(v['mean_c_l'])} |")
    lines += ["", "![every held-out photo with its scores](photos.png)", ""]
    for m, o in rep["ordering"].items():
        lines += [f"## Clear photo ranked above a degraded one: {MEASURE_NAMES[m]}", "",
                  f"Share of pairs where the clear photo's value is strictly higher (pairs in brackets; a tie "
                  f"is not ordered; target {_pct(rep['target'])}).", "",
                  "All (clear photo, degraded photo) pairs:", "", *_order_table(o, names, "all_pairs"), "",
                  "Same-photo pairs (each copy against the photo it was made from):", "",
                  *_order_table(o, names, "same_photo"), "",
                  f"Overall: {o['overall']['all_pairs']['ordered']} of {o['overall']['all_pairs']['n_pairs']} pairs "
                  f"ordered, {o['overall']['all_pairs']['tied']} tied, concordance (ties half) "
                  f"{f(o['overall']['all_pairs']['concordance'])}; same photo "
                  f"{o['overall']['same_photo']['ordered']} of {o['overall']['same_photo']['n_pairs']} "
                  f"({o['overall']['same_photo']['tied']} tied). "
                  f"Target met: **{'yes' if rep['target_met'][m]['overall'] else 'no'}**."]
        if o["moderate"] is not None:
            a = o["moderate"]["all_pairs"]
            lines += ["", f"Moderate severities ({MODERATE[0]}-{MODERATE[1]}) pooled: {a['ordered']} of "
                      f"{a['n_pairs']} pairs ordered ({_pct(a['share_ordered'])}, {a['tied']} tied); target met: "
                      f"**{'yes' if rep['target_met'][m]['moderate'] else 'no'}**."]
        lines.append("")
    if "measured" in rep:
        lines += checks_markdown(rep["measured"], names, MEASURE_NAMES)
    lines += ["![degraded examples](examples.png)", "",
              "Per-photo and per-copy scores: `report.json` (`photos`, `copies`), `../scores/real.jsonl`, "
              "`../scores/real_degraded.jsonl`.", ""]
    return "\n".join(lines)


def _caption(row: dict) -> str:
    m = row_measures(row)
    es = "" if m["expected_visibility"] is None else f", E[S] {m['expected_visibility']:.1f}"
    return f"S_L {row['visibility']}{es}, DPCS {row['dpcs']:.1f}"


def plot_photos(photos: Sequence[RealPhoto], images: Mapping[str, Path], rows: Mapping[str, dict], path: Path,
                columns: int) -> Path:
    """One tall PNG: every photo (as scored) captioned with its S_L, E[S] and DPCS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_rows = -(-len(photos) // columns)
    fig, axes = plt.subplots(n_rows, columns, figsize=(2.4 * columns, 1.75 * n_rows + 0.4), squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        ax.set_xticks([])
        ax.set_yticks([])
        if k >= len(photos):
            ax.axis("off")
            continue
        p = photos[k]
        ax.imshow(load_image(images[p.id], max_side=256))
        ax.set_title(f"{_caption(rows[p.id])}\n{p.folder}/{Path(p.id).stem[:18]}", fontsize=6.5)
    fig.suptitle("Held-out real photos, scored as they are by the demo's model", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.3 / fig.get_figheight()))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_examples(photos: Sequence[RealPhoto], images: Mapping[str, Path], copies: Sequence[Copy],
                  copy_paths: Mapping[str, Path], rows: Mapping[str, dict], path: Path, n_photos: int = 4) -> Path:
    """A grid: a few photos (rows) as they are and under each degradation (columns, at the
    severity that photo's copy got), captioned with the model's scores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pick = [photos[k * len(photos) // min(n_photos, len(photos))] for k in range(min(n_photos, len(photos)))]
    names = list(dict.fromkeys(c.degradation for c in copies))
    fig, axes = plt.subplots(len(pick), 1 + len(names), figsize=(2.5 * (1 + len(names)), 2.0 * len(pick)),
                             squeeze=False)
    for r, p in enumerate(pick):
        cells = [("as it is", images[p.id], rows[p.id])]
        for n in names:
            c = next(c for c in copies if c.photo == p.id and c.degradation == n)
            cells.append((f"{n} {c.severity}", copy_paths[c.id], rows[c.id]))
        for ax, (label, src, row) in zip(axes[r], cells, strict=True):
            ax.imshow(load_image(src, max_side=320))
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{label}: {_caption(row)}", fontsize=6.5)
        axes[r][0].set_ylabel(Path(p.id).stem[:16], fontsize=6.5)
    fig.suptitle("Held-out real photos and degraded copies, scored by the demo's model", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def score_images(scorer, images: Mapping[str, Path], target: Path) -> dict[str, dict]:
    """Score ``{id: png}`` into ``target`` (JSONL, rewritten); a photo that fails raises naming it."""
    from ..scoring import score_dataset
    from ..scoring.inputs import ImageInputs, InputItem

    target.parent.mkdir(parents=True, exist_ok=True)
    target.unlink(missing_ok=True)
    score_dataset(scorer, ImageInputs([InputItem(i, path=p) for i, p in images.items()], str(target)),
                  target, progress=False)
    rows = read_jsonl(target)
    bad = [r for r in rows if r.get("error")]
    if bad:
        raise ValueError(f"{target}: {len(bad)} image(s) could not be scored, e.g. {bad[0]['id']}: {bad[0]['error']}")
    return {str(r["id"]): r for r in rows}


def stage_real_photos(ctx: StageContext) -> dict:
    """Score the held-out real photos and their degraded copies; write the ordering report."""
    s = ctx.config.real
    root = resolve_path(s.root)
    photos = select_photos(heldout_photos(root), s.max_photos)
    out_dir = ctx.path(REPORT_DIR)
    frames = {p.id: photo_frame(p, s.max_side) for p in photos}
    clear, copies, copy_paths = make_images(s, photos, out_dir, list(frames.values()))
    folders = {p.folder: sum(q.folder == p.folder for q in photos) for p in photos}
    ctx.say(f"{len(photos)} held-out real photos ({', '.join(f'{g} {n}' for g, n in folders.items())}); "
            f"{len(copies)} degraded copies ({', '.join(s.degradations)} at severities {s.severities})")
    scorer = open_scorer(ctx)
    clear_rows = score_images(scorer, clear, ctx.path(REAL_SCORES))
    copy_rows = score_images(scorer, copy_paths, ctx.path(DEGRADED_SCORES))
    order = orderings(clear_rows, copy_rows, copies)
    checks = measured_checks(frames, clear, clear_rows, copies, copy_paths, copy_rows,
                             degradations=check_degradations(s.degradations), severities=s.severities, seed=s.seed,
                             size=input_size(scorer), out_dir=out_dir, file_name=_file_name,
                             score=lambda images: score_images(scorer, images, ctx.path(COUNTERFACTUAL_SCORES)))
    data = (f"{len(photos)} real road photos from {s.root} ("
            + ", ".join(f"{g}: {n}" for g, n in folders.items())
            + "), the held-out side of its fixed split (split.json; training uses only the other side), "
            "public fixtures with their licences (data_cards/real_fixtures.md; not the paper's data); each "
            f"resized to at most {s.max_side} px, scored as it is (daytime, no weather: the 'clear' photos) and as "
            f"{len(copies)} copies degraded here with the data package's operators")
    rep = {"data": data, "root": s.root, "folders_used": folders,
           "scorer": {"visibility_route": scorer.config.visibility_route,
                      "lane_clarity_logit": scorer.config.lane_clarity_logit},
           "degradations": s.degradations, "severities": list(s.severities),
           "copies_per_degradation": s.copies_per_degradation, "max_side": s.max_side, "seed": s.seed,
           "target": ORDER_TARGET,
           "target_met": {m: {"overall": bool(o["overall"]["all_pairs"]["share_ordered"] >= ORDER_TARGET),
                              "moderate": None if o["moderate"] is None
                              else bool(o["moderate"]["all_pairs"]["share_ordered"] >= ORDER_TARGET)}
                          for m, o in order.items()},
           "folders": folder_means(photos, clear_rows), "ordering": order, "measured": checks,
           "comparison": compare_means(clear_rows, copy_rows, copies),
           "photos": [{"id": p.id, "folder": p.folder, **row_measures(clear_rows[p.id]),
                       "dpcs": clear_rows[p.id]["dpcs"], "c_l": clear_rows[p.id]["c_l"]} for p in photos],
           "copies": [{"id": c.id, "photo": c.photo, "degradation": c.degradation, "severity": c.severity,
                       **row_measures(copy_rows[c.id]), "dpcs": copy_rows[c.id]["dpcs"]} for c in copies]}
    (out_dir / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    (out_dir / "report.md").write_text(report_markdown(rep))
    plot_photos(photos, clear, clear_rows, out_dir / "photos.png", s.figure_columns)
    plot_examples(photos, clear, copies, copy_paths, {**clear_rows, **copy_rows}, out_dir / "examples.png")
    for m, o in order.items():
        a = o["overall"]["all_pairs"]
        ctx.say(f"{MEASURE_NAMES[m]}: clear photo higher in {a['ordered']} of {a['n_pairs']} pairs "
                f"({_pct(a['share_ordered'])}, {a['tied']} tied; target {_pct(ORDER_TARGET)})")
    summary = measured_summary(checks)
    for m, v in summary["pairs"].items():
        srcc = summary["srcc"][m]
        ctx.say(f"{MEASURE_NAMES[m]}: measured pairs ordered {_pct(v['share_ordered'])} of {v['n_pairs']}, SRCC with "
                f"the measured visibility {'-' if srcc is None else f'{srcc:.2f}'}; contrast kept within 1: "
                f"{_pct(summary['counterfactual'][m]['contrast_kept'])}, paint removed lower: "
                f"{_pct(summary['counterfactual'][m]['paint_removed'])}")
    return {"n_photos": len(photos), "n_highway": len(photos), "n_degraded": len(copies), "data": data,
            "folders": rep["folders"], "comparison": rep["comparison"], "target": ORDER_TARGET,
            "target_met": rep["target_met"], "scorer": rep["scorer"], "severities": rep["severities"],
            "ordering": {m: {"overall": o["overall"], "moderate": o["moderate"],
                             "by_severity": {k: v["overall"] for k, v in o["by_severity"].items()}}
                         for m, o in order.items()}, "measured": summary}
