"""The real-photo report's measured checks (docs/method.md, "Evaluation"; docs/results.md, "The pair
check's reference"): the held-out photos' copies labelled by measurement, the pairs ordered against
that label, what each severity does to the paint, and the counterfactual edits.

* :func:`measured_reference`: every image of a photo with a paint mask (the photo as it is and its
  copies) gets the visibility measured at that mask (:func:`cleanmap_train.data.copy_labels.measured_labels`),
  at the scorer's input size: what the model sees, and how its training copies are labelled.
* :func:`measured_pairs`: for each visibility measure of the scorer, the share of pairs of one photo's
  images ordered as the measured label orders them, counting only the pairs whose labels differ by
  at least :data:`~cleanmap_train.data.copy_labels.PAIR_MARGIN` (:func:`~cleanmap_train.evaluation.ordering.measured_order`):
  the photo against each copy (by degradation and severity) and every two images of the photo.
* :func:`severity_section`: per degradation and severity, the measured drop on the real copies beside
  the same operator on synthetic scenes (:func:`~cleanmap_train.data.copy_labels.synthetic_severity_effect`).
* :func:`counterfactual_images` and :func:`counterfactual_section`: the contrast-keeping edits and the
  paint removal of :mod:`cleanmap_train.evaluation.counterfactual`, scored beside the photo as it is,
  with the measured label's own change.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from ..data.copy_labels import (
    PAIR_MARGIN,
    measured_labels,
    severity_effect,
    severity_notes,
    survives_input_size,
    synthetic_severity_effect,
)
from ..data.frame import Frame
from ..data.images import load_image
from ..evaluation.counterfactual import (
    CONTRAST_KEEPING,
    EDIT_DESCRIPTIONS,
    PAINT_REMOVED,
    TOLERANCE,
    apply_edit,
    counterfactual_summary,
    edit_plan,
)
from ..evaluation.ordering import measured_order
from ..evaluation.peers import PEERS, peer_comparison, peer_measures
from .real_ordering import Copy

#: Pair-check targets: the share of measured pairs ordered by E[S] and by S_L.
PAIR_TARGETS = {"expected_visibility": 0.90, "s_l": 0.85}
#: Counterfactual targets: S_L within the tolerance under contrast-keeping edits, lower with the paint removed.
KEPT_TARGET, REMOVED_TARGET = 0.90, 0.95
#: Synthetic scenes per degradation in the severity comparison (128 px: about a second in all).
SYNTHETIC_SCENES = 12
COUNTERFACTUAL_DIR = "counterfactual"


def _read(path: Path) -> np.ndarray:
    return np.asarray(load_image(path))


def input_size(scorer) -> int | None:
    """The square input side of a scorer's vision tower (None when it does not say)."""
    vision = getattr(getattr(getattr(scorer, "model", None), "config", None), "vision", None)
    size = getattr(vision, "image_size", None)
    return int(size) if isinstance(size, int) else None


def usable_masks(frames: Mapping[str, Frame], size: int | None) -> dict[str, np.ndarray]:
    """The paint masks of the photos that have one and whose paint survives the input side ``size``."""
    return {p: f.lane_mask for p, f in frames.items()
            if f.lane_mask is not None and survives_input_size(f.lane_mask, size)}


def measured_reference(frames: Mapping[str, Frame], clear: Mapping[str, Path], copies: Sequence[Copy],
                       copy_paths: Mapping[str, Path], size: int | None = None
                       ) -> tuple[dict[str, int], dict[str, dict[str, float]]]:
    """``(labels, peers)`` of the photos with a paint mask and their copies: image id -> S_L measured
    at the photo's paint mask (at the scorer's input side ``size``,
    :func:`~cleanmap_train.data.copy_labels.at_input_size`), and image id -> the generic peers of
    the same image (:func:`~cleanmap_train.evaluation.peers.peer_measures`), read in one pass."""
    masks = usable_masks(frames, size)
    todo = [(p, clear[p], p) for p in masks] + [(c.id, copy_paths[c.id], c.photo) for c in copies if c.photo in masks]
    labels, peers = {}, {}
    for image_id, path, photo in todo:
        image = _read(path)
        labels.update(measured_labels([(image_id, image, masks[photo])], size))
        peers[image_id] = peer_measures(image)
    return labels, peers


def reference_srcc(labels: Mapping[str, float], values: Mapping[str, Mapping[str, float]],
                   peers: Mapping[str, Mapping[str, float]]) -> dict:
    """:func:`~cleanmap_train.evaluation.peers.peer_comparison` against the measured label over every
    labelled image (the photos and all their copies): the model's measures (``values``) and the peers."""
    ids = list(labels)
    return peer_comparison([labels[i] for i in ids], {m: [v[i] for i in ids] for m, v in values.items()},
                           {n: [peers[i][n] for i in ids] for n in PEERS})


def measured_pairs(labels: Mapping[str, float], values: Mapping[str, Mapping[str, float]],
                   copies: Sequence[Copy]) -> dict:
    """Per measure (``values``: name -> {image id -> value}): ``{"overall", "by_degradation",
    "by_severity", "cells"}`` of the photo-against-copy pairs and ``"within_photo"``, every two images
    of one photo; each the counts of :func:`~cleanmap_train.evaluation.ordering.measured_order`."""
    mine = [c for c in copies if c.id in labels and c.photo in labels]
    family: dict[str, list[str]] = {}
    for c in mine:
        family.setdefault(c.photo, [c.photo]).append(c.id)
    out = {}
    for m, v in values.items():
        def order(cs, v=v):
            return measured_order((labels[c.photo], v[c.photo], labels[c.id], v[c.id]) for c in cs)

        names = list(dict.fromkeys(c.degradation for c in mine))
        sevs = sorted({c.severity for c in mine})
        within = [(labels[a], v[a], labels[b], v[b]) for ids in family.values()
                  for i, a in enumerate(ids) for b in ids[i + 1:]]
        out[m] = {"overall": order(mine),
                  "by_degradation": {n: order([c for c in mine if c.degradation == n]) for n in names},
                  "by_severity": {str(s): order([c for c in mine if c.severity == s]) for s in sevs},
                  "cells": {n: {str(s): order([c for c in mine if c.degradation == n and c.severity == s])
                                for s in sevs} for n in names},
                  "within_photo": measured_order(within)}
    return out


def severity_section(labels: Mapping[str, float], copies: Sequence[Copy], degradations: Mapping[str, tuple],
                     severities: Sequence[int], seed: int = 0) -> dict:
    """The measured drop per degradation and severity on the real copies and on synthetic scenes."""
    real = severity_effect((c.degradation, c.severity, labels[c.photo], labels[c.id])
                           for c in copies if c.id in labels)
    synthetic = synthetic_severity_effect(degradations, severities, n_scenes=SYNTHETIC_SCENES, seed=seed)
    return {"real": real, "synthetic": synthetic, "notes": severity_notes(real, synthetic),
            "synthetic_scenes": SYNTHETIC_SCENES, "margin": PAIR_MARGIN}


def counterfactual_images(frames: Mapping[str, Frame], out_dir: Path, file_name) -> dict[tuple[str, str], Path]:
    """Write the counterfactual edits of every photo (:func:`~cleanmap_train.evaluation.counterfactual.edit_plan`)
    under ``out_dir/<edit>/``; ``file_name(photo id)`` names the PNG. Returns (photo id, edit) -> PNG."""
    ids = list(frames)
    plan = edit_plan(ids, {p: frames[p].lane_mask is not None for p in ids})
    paths = {}
    for pid, edit in plan:
        f = frames[pid]
        image = apply_edit(edit, f.image, f.horizon_row(), f.lane_mask)
        target = out_dir / edit / file_name(pid)
        target.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(image).save(target, compress_level=1)
        paths[(pid, edit)] = target
    return paths


def counterfactual_section(values: Mapping[str, Mapping[str, float]], edited: Mapping[str, Mapping[tuple, float]],
                           frames: Mapping[str, Frame], paths: Mapping[tuple[str, str], Path],
                           size: int | None = None) -> dict:
    """:func:`~cleanmap_train.evaluation.counterfactual.counterfactual_summary` of each measure
    (``values``: name -> {photo id -> value}, ``edited``: name -> {(photo id, edit) -> value}), and
    of the visibility measured at the paint (``"measured"``: photos with a mask), with the targets."""
    out = {m: counterfactual_summary(values[m], edited[m]) for m in values}
    masks = usable_masks(frames, size)
    base = measured_labels(((p, frames[p].image, m) for p, m in masks.items()), size)
    measured = measured_labels(((f"{p}|{e}", _read(paths[(p, e)]), masks[p]) for p, e in paths if p in masks), size)
    out["measured"] = counterfactual_summary(base, {tuple(k.split("|", 1)): v for k, v in measured.items()})
    out["targets"] = {"contrast_kept_within": KEPT_TARGET, "paint_removed_lower": REMOVED_TARGET,
                      "tolerance": TOLERANCE}
    return out


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _share(cell: Mapping) -> str:
    return "-" if not cell["n_pairs"] else f"{_pct(cell['share_ordered'])} ({cell['n_pairs']})"


def measured_markdown(pairs: Mapping, severity: Mapping, names: Sequence[str], measure_names: Mapping[str, str]
                      ) -> list[str]:
    """The measured pair check and the severity table as Markdown lines."""
    lines = ["## What each severity does to the paint (measured)", "",
             "Mean drop of the visibility measured at the photo's paint mask (the generator's label, "
             "cleanmap_train.data.visibility) from the photo to its copy, and in brackets the share of copies "
             f"lowered by at least {severity['margin']} points; beside it the same operator alone on "
             f"{severity['synthetic_scenes']} synthetic scenes under its condition's lighting.", ""]
    sevs = sorted({s for by in severity["real"].values() for s in by}, key=int)
    lines += ["| degradation | " + " | ".join(f"severity {s}: real / synthetic" for s in sevs) + " |",
              "|---|" + "---|" * len(sevs)]
    for n, by in severity["real"].items():
        cells = []
        for s in sevs:
            r, y = by.get(s), severity["synthetic"].get(n, {}).get(s)
            cells.append(("-" if r is None else f"{r['mean_drop']:.1f} ({_pct(r['share_lowered'])})") + " / "
                         + ("-" if y is None else f"{y['mean_drop']:.1f} ({_pct(y['share_lowered'])})"))
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += [""] + [f"* {t}" for t in severity["notes"]] + ([""] if severity["notes"] else [])
    lines += ["## Pairs ordered as their measured visibility", "",
              f"Pairs of images of one photo whose measured visibilities differ by at least {PAIR_MARGIN} points; "
              "a pair is ordered when the image measured clearer scores strictly higher (pairs in brackets; "
              "targets " + ", ".join(f"{measure_names.get(m, m)} {_pct(t)}" for m, t in PAIR_TARGETS.items()) + ").", ""]
    for m, rep in pairs.items():
        lines += [f"### {measure_names.get(m, m)}", "",
                  "| severity | " + " | ".join(names) + " | all |", "|---|" + "---|" * (len(names) + 1)]
        for s, cell in rep["by_severity"].items():
            lines.append(f"| {s} | " + " | ".join(_share(rep["cells"][n][s]) if n in rep["cells"] else "-"
                                                   for n in names) + f" | **{_share(cell)}** |")
        lines.append("| all | " + " | ".join(_share(rep["by_degradation"][n]) if n in rep["by_degradation"] else "-"
                                             for n in names) + f" | **{_share(rep['overall'])}** |")
        o, w = rep["overall"], rep["within_photo"]
        lines += ["", f"Photo against copy: {o['ordered']} of {o['n_pairs']} ordered, {o['tied']} tied "
                  f"({o['n_below_margin']} pairs closer than {PAIR_MARGIN} left out); every two images of a photo: "
                  f"{w['ordered']} of {w['n_pairs']} ordered ({_pct(w['share_ordered'])}), {w['tied']} tied.", ""]
    return lines


def counterfactual_markdown(section: Mapping, measure_names: Mapping[str, str]) -> list[str]:
    """The counterfactual checks as Markdown lines."""
    t = section["targets"]
    measures = [m for m, v in section.items() if m != "targets" and isinstance(v, dict)]
    edits = [e for e in (*CONTRAST_KEEPING, "contrast_kept", PAINT_REMOVED) if any(e in section[m] for m in measures)]
    lines = ["## Counterfactual checks", "",
             f"Each photo edited so that its paint keeps its contrast (the score should stay within {t['tolerance']:g}; "
             f"target {_pct(t['contrast_kept_within'])} of photos for S_L) or loses its paint (the score should "
             f"fall; target {_pct(t['paint_removed_lower'])}). Cells: share within {t['tolerance']:g} / share lower, "
             "mean change; `measured` is the visibility measured at the paint mask (the photos with one).", "",
             "| edit | photos | " + " | ".join(measure_names.get(m, m) for m in measures) + " |",
             "|---|---|" + "---|" * len(measures)]
    for e in edits:
        n = next(section[m][e]["n"] for m in measures if e in section[m])
        label = "all contrast-keeping edits" if e == "contrast_kept" else EDIT_DESCRIPTIONS[e]
        cells = []
        for m in measures:
            c = section[m].get(e)
            cells.append("-" if c is None else f"{_pct(c['within'])} / {_pct(c['lower'])}, {c['mean_delta']:+.2f}")
        lines.append(f"| {label} | {n} | " + " | ".join(cells) + " |")
    return lines + [""]


def measured_checks(frames: Mapping[str, Frame], clear: Mapping[str, Path], clear_rows: Mapping[str, Mapping],
                    copies: Sequence[Copy], copy_paths: Mapping[str, Path], copy_rows: Mapping[str, Mapping], *,
                    degradations: Mapping[str, tuple], severities: Sequence[int], seed: int, size: int | None,
                    out_dir: Path, score, file_name) -> dict:
    """Every check of this module on one scored set of photos and copies.

    ``score({id: png}) -> {id: row}`` scores the counterfactual images (written under
    ``out_dir/counterfactual/``, :func:`counterfactual_images`); ``size`` is the scorer's input side
    (:func:`input_size`). Returns ``{"input_size", "n_labelled", "pairs", "severity", "srcc",
    "counterfactual"}``."""
    from .real_ordering import MEASURES, row_measures

    labels, peers = measured_reference(frames, clear, copies, copy_paths, size)
    rows = {**clear_rows, **copy_rows}
    values = {m: {k: row_measures(r)[m] for k, r in rows.items()} for m in MEASURES}
    paths = counterfactual_images(frames, out_dir / COUNTERFACTUAL_DIR, file_name)
    cf_rows = score({f"{e}/{p}": q for (p, e), q in paths.items()})
    edited = {m: {(p, e): row_measures(cf_rows[f"{e}/{p}"])[m] for p, e in paths} for m in MEASURES}
    base = {m: {p: values[m][p] for p in frames} for m in MEASURES}
    return {"input_size": size, "n_labelled": len(labels), "margin": PAIR_MARGIN, "labels": labels,
            "pairs": measured_pairs(labels, values, copies),
            "severity": severity_section(labels, copies, degradations, severities, seed),
            "srcc": reference_srcc(labels, {m: {i: values[m][i] for i in labels} for m in MEASURES}, peers),
            "counterfactual": counterfactual_section(base, edited, frames, paths, size)}


def checks_markdown(checks: Mapping, names: Sequence[str], measure_names: Mapping[str, str]) -> list[str]:
    """The measured checks (:func:`measured_checks`) as Markdown lines."""
    from ..evaluation.peers import comparison_markdown

    size = checks["input_size"]
    lines = ["## The copies' measured visibility", "",
             f"{checks['n_labelled']} images (the photos with a paint mask and their copies) are labelled by measurement: "
             "the visibility measured at the photo's paint mask, as the generator labels a synthetic image"
             + (f", at the scorer's input ({size} px square, as its training copies are measured)" if size else "")
             + ".", ""]
    lines += measured_markdown(checks["pairs"], checks["severity"], names, measure_names)
    lines += ["## Ranking against the measured visibility", "",
              *comparison_markdown(checks["srcc"], "the measured visibility"), ""]
    lines += counterfactual_markdown(checks["counterfactual"], {**measure_names, "measured": "measured"})
    return lines


def measured_summary(checks: Mapping) -> dict:
    """The headline figures of :func:`measured_checks` (what the stage's marker and the README keep)."""
    cf = checks["counterfactual"]
    return {"n_labelled": checks["n_labelled"], "input_size": checks["input_size"],
            "pairs": {m: {k: v["overall"][k] for k in ("n_pairs", "ordered", "tied", "share_ordered")}
                      for m, v in checks["pairs"].items()},
            "pairs_by_degradation": {m: {n: c["share_ordered"] for n, c in v["by_degradation"].items()}
                                     for m, v in checks["pairs"].items()},
            "srcc": {**{m: e["srcc"] for m, e in checks["srcc"]["model"].items()},
                     **{m: e["srcc"] for m, e in checks["srcc"]["peers"].items()}},
            "counterfactual": {m: {"contrast_kept": cf[m]["contrast_kept"]["within"] if "contrast_kept" in cf[m] else None,
                                   "paint_removed": cf[m][PAINT_REMOVED]["lower"] if PAINT_REMOVED in cf[m] else None}
                               for m in cf if m != "targets" and isinstance(cf[m], dict)},
            "severity_notes": checks["severity"]["notes"]}
