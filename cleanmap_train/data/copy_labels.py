"""Measured visibility labels of degraded real photos (docs/method.md, "Synthetic data", factor S_L).

A degraded copy of a real photo is labelled as the generator labels a synthetic image: its
visibility S_L is measured from the copy's pixels at the photo's paint mask, the paint before
degradation (:func:`~.visibility.measure_visibility`), never read off the operator's severity.
The training copies get that label from :func:`~.synth.apply_plan` (:func:`~.photos.degrade_photos`,
at the training image size); a report's held-out copies get it from :func:`measured_labels` at the
scorer's input size (:func:`at_input_size`: what the model sees, and how the training copies are
measured), and it is the reference of the pair
check (:func:`cleanmap_train.evaluation.ordering.measured_order`: a pair counts where two measured
visibilities differ by at least :data:`PAIR_MARGIN`).

Severity on real photos and on synthetic scenes: :func:`severity_effect` tabulates per operator
and severity how far the copies' measured visibility falls below the photo's own;
:func:`synthetic_severity_effect` does the same on the generator's scenes, each rendered under the
lighting of the condition the operator defines (:func:`condition_lighting`: night scenes at night,
rain, snow and fog overcast). :func:`severity_notes` names the operators whose moderate severity
lowers the measured visibility by :data:`PAIR_MARGIN` in fewer than half of the real photos, with
what the same severity does on synthetic scenes: their moderate copies mostly tie with the photo,
and the pair check rightly leaves those pairs out.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import cv2
import numpy as np

from .conditions import CONDITION_RECIPES
from .degrade import OPERATORS
from .photos import RESIZED_PAINT_COVERAGE
from .visibility import measure_visibility

#: Two measured visibilities (0..10) closer than this are no ordering a scorer must get right.
PAIR_MARGIN = 2
#: The severity at which :func:`severity_notes` checks that an operator lowers visibility.
NOTE_SEVERITY = 3
#: The share of photos below which an operator's :data:`NOTE_SEVERITY` gets a note.
NOTE_SHARE = 0.5


def survives_input_size(mask: np.ndarray, size: int | None) -> bool:
    """Whether any paint of ``mask`` is left at the input side ``size`` (:func:`at_input_size`); a
    photo whose paint vanishes there has no measured label and is left out of the checks."""
    if size is None:
        return bool(np.asarray(mask).any())
    cover = cv2.resize(np.asarray(mask, np.float32), (size, size), interpolation=cv2.INTER_AREA)
    return bool((cover >= RESIZED_PAINT_COVERAGE).any())


def at_input_size(image: np.ndarray, mask: np.ndarray, size: int | None) -> tuple[np.ndarray, np.ndarray]:
    """``image`` and its paint ``mask`` as a scorer of input side ``size`` sees them: squashed to a
    ``size`` square (``cv2.INTER_AREA``; a pixel stays paint where at least
    :data:`~.photos.RESIZED_PAINT_COVERAGE` of it was), as :func:`~.photos.load_photo` makes the
    training copies. ``size`` None returns both as they are."""
    if size is None:
        return image, mask
    small = cv2.resize(np.asarray(image), (size, size), interpolation=cv2.INTER_AREA)
    cover = cv2.resize(np.asarray(mask, np.float32), (size, size), interpolation=cv2.INTER_AREA)
    return small, cover >= RESIZED_PAINT_COVERAGE


def measured_labels(items: Iterable[tuple[str, np.ndarray, np.ndarray]], size: int | None = None) -> dict[str, int]:
    """``(image id, (H, W, 3) uint8 image, (H, W) bool paint mask)`` -> ``{id: S_L}``, each measured
    at the mask (at the input side ``size`` of :func:`at_input_size`, or as given); an unusable mask
    raises ``ValueError`` naming the image."""
    out = {}
    for image_id, image, mask in items:
        try:
            out[image_id] = measure_visibility(*at_input_size(image, mask, size)).score
        except ValueError as e:
            raise ValueError(f"{image_id}: {e}") from None
    return out


def _cell(drops: Sequence[tuple[float, float]]) -> dict:
    a = np.asarray(drops, np.float64).reshape(-1, 2)
    d = a[:, 0] - a[:, 1]
    return {"n": int(len(a)), "mean_photo": float(a[:, 0].mean()), "mean_copy": float(a[:, 1].mean()),
            "mean_drop": float(d.mean()), "share_lowered": float(np.mean(d >= PAIR_MARGIN))}


def severity_effect(rows: Iterable[tuple[str, int, float, float]]) -> dict[str, dict[str, dict]]:
    """``(degradation, severity, photo's label, copy's label)`` rows -> ``{degradation: {"<severity>":
    {"n", "mean_photo", "mean_copy", "mean_drop", "share_lowered"}}}``: ``share_lowered`` is the
    share of copies measured at least :data:`PAIR_MARGIN` below their photo. Severities ascend."""
    groups: dict[str, dict[int, list]] = {}
    for name, sev, photo, copy in rows:
        groups.setdefault(name, {}).setdefault(int(sev), []).append((photo, copy))
    return {n: {str(s): _cell(g[s]) for s in sorted(g)} for n, g in groups.items()}


def condition_lighting(op: str, options: Mapping[str, object] | None = None) -> str:
    """The scene lighting of the condition whose primary operator is ``op`` with these options
    (:data:`~.conditions.CONDITION_RECIPES`: ``night`` -> night, ``fog`` -> overcast); ``day`` when
    no condition has it as its primary."""
    opts = dict(options or {})
    for r in CONDITION_RECIPES.values():
        if r.primary == op and dict(r.primary_options) == opts:
            return r.lighting
    return "day"


def synthetic_severity_effect(degradations: Mapping[str, tuple[str, Mapping]], severities: Sequence[int], *,
                              n_scenes: int = 20, seed: int = 0, image_size: int = 128) -> dict[str, dict[str, dict]]:
    """:func:`severity_effect` on synthetic scenes: ``n_scenes`` scenes of the generator (the streams
    of :func:`~.synth.image_rng` with ``seed``), each under the lighting of the operator's condition,
    degraded by each operator alone at each severity and measured at the scene's exact lane mask.

    ``degradations``: name -> (operator, options), as the report applies them."""
    from .scenes import render_scene, sample_scene
    from .synth import image_rng

    rows = []
    for name, (op, options) in degradations.items():
        fn = OPERATORS[op].fn
        lighting = condition_lighting(op, options)
        for i in range(n_scenes):
            rng = image_rng(seed, i, 0)
            frame = render_scene(sample_scene(rng, lighting), image_size, rng)
            photo = measure_visibility(frame.image, frame.lane_mask).score
            for k, sev in enumerate(severities):
                out = fn(frame, sev, image_rng(seed, i, 2 + k), **dict(options))
                rows.append((name, sev, photo, measure_visibility(out.image, frame.lane_mask).score))
    return severity_effect(rows)


def severity_notes(real: Mapping[str, Mapping[str, dict]], synthetic: Mapping[str, Mapping[str, dict]] | None = None,
                   severity: int = NOTE_SEVERITY) -> list[str]:
    """One sentence per degradation whose copies at ``severity`` are measured at least
    :data:`PAIR_MARGIN` below their photo in fewer than :data:`NOTE_SHARE` of the photos, with the
    synthetic scenes' figure at the same severity where ``synthetic`` has it."""
    notes = []
    for name, by_sev in real.items():
        cell = by_sev.get(str(severity))
        if cell is None or cell["share_lowered"] >= NOTE_SHARE:
            continue
        first = next((int(s) for s, c in by_sev.items() if c["share_lowered"] >= NOTE_SHARE), None)
        text = (f"{name}: at severity {severity} the real copies are measured {cell['mean_drop']:.1f} points below "
                f"their photo on average, lowered by {PAIR_MARGIN}+ in {100 * cell['share_lowered']:.0f}% of photos")
        syn = (synthetic or {}).get(name, {}).get(str(severity))
        if syn is not None:
            text += (f" (synthetic scenes: {syn['mean_drop']:.1f} points, {100 * syn['share_lowered']:.0f}%)")
        text += ("; its moderate copies mostly keep the paint as visible as the photo, so the measured pair check "
                 "leaves them out" + ("" if first is None else f"; from severity {first} on it lowers most photos")) + "."
        notes.append(text)
    return notes
