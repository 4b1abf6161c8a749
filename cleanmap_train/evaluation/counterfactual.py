"""Counterfactual checks of a lane-visibility score (docs/method.md, "Evaluation"; CleanMAP, CVPR-W
2025: lane visibility is not brightness or contrast).

Each check edits one photo in a way whose effect on the lane paint is known, and asks whether a
score moves the way the paint does:

* **contrast kept** (:data:`CONTRAST_KEEPING`): a global exposure gain, a gamma, a warm or cool
  white balance, a brighter sky with the road untouched. The paint keeps its contrast with the
  road beside it, so the score should stay put (within :data:`TOLERANCE`).
* **paint removed** (:func:`cleanmap_train.data.paint.remove_paint`): the same photo with its lane
  paint inpainted from the road around it (``cv2.inpaint``, Telea, along the widened paint mask).
  Nothing is left to see, so the score should fall.

The visibility measure of the data package (:func:`cleanmap_train.data.visibility.measure_visibility`,
CIELAB contrast of the paint against the road beside it) is judged by the same edits, and a report
gives its changes beside the scorer's. CIELAB lightness is a cube root of luminance, so a darker
exposure lowers the measured contrast (that is how the generator labels night); on the 92 held-out
fixture photos with a paint mask, at 640 px, the measure stays within a point in 86% (exposure x0.8)
to 100% (white balance, sky) of the photos and falls by 8.9 points on average with the paint removed
(at the demo scorer's 128 px: 90% of the photos pooled over the edits, 8.3 points; docs/results.md).

:func:`edit_plan` spreads the edits over the photos (each photo gets :data:`EDITS_PER_PHOTO` of
them, in turn), :func:`counterfactual_summary` counts, per edit, how often a score stays within the
tolerance, falls or rises. Pure functions over arrays and plain values.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ..data.paint import remove_paint

#: A contrast-keeping edit leaves a score "unchanged" when it moves by at most this much (S_L points).
TOLERANCE = 1.0
#: Contrast-keeping edits each photo gets (in turn over :data:`CONTRAST_KEEPING`), besides paint removal.
EDITS_PER_PHOTO = 1
PAINT_REMOVED = "paint_removed"


def _float(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
    return img.astype(np.float32) * (1.0 / 255.0)


def _uint8(x: np.ndarray) -> np.ndarray:
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def gain(image: np.ndarray, g: float) -> np.ndarray:
    """A global exposure gain (every channel times ``g``, clipped)."""
    return _uint8(_float(image) * np.float32(g))


def gamma(image: np.ndarray, g: float) -> np.ndarray:
    """A global tone curve ``x ** g`` on [0, 1]."""
    return _uint8(_float(image) ** np.float32(g))


def white_balance(image: np.ndarray, rgb: Sequence[float]) -> np.ndarray:
    """A colour cast: each channel times its gain."""
    return _uint8(_float(image) * np.asarray(rgb, np.float32).reshape(1, 1, 3))


def bright_sky(image: np.ndarray, horizon: float, strength: float = 0.6) -> np.ndarray:
    """The rows above ``horizon`` blended towards white (``strength`` of the way), fading over 2%
    of the height just above it; the road below is untouched."""
    x = _float(image)
    h = x.shape[0]
    rows = np.arange(h, dtype=np.float32) + 0.5
    fade = max(1.0, 0.02 * h)
    w = (np.clip((horizon - rows) / fade, 0.0, 1.0) * strength)[:, None, None]
    return _uint8(x * (1.0 - w) + w)


#: The contrast-keeping edits: name -> fn(image, horizon row).
CONTRAST_KEEPING: Mapping[str, Callable[[np.ndarray, float], np.ndarray]] = {
    "gain_0.8": lambda im, hz: gain(im, 0.8),
    "gain_1.25": lambda im, hz: gain(im, 1.25),
    "gamma_0.8": lambda im, hz: gamma(im, 0.8),
    "gamma_1.25": lambda im, hz: gamma(im, 1.25),
    "warm": lambda im, hz: white_balance(im, (1.1, 1.0, 0.85)),
    "cool": lambda im, hz: white_balance(im, (0.88, 1.0, 1.12)),
    "bright_sky": lambda im, hz: bright_sky(im, hz),
}
EDIT_DESCRIPTIONS: Mapping[str, str] = {
    "gain_0.8": "exposure x0.8", "gain_1.25": "exposure x1.25", "gamma_0.8": "gamma 0.8",
    "gamma_1.25": "gamma 1.25", "warm": "warm white balance (R x1.1, B x0.85)",
    "cool": "cool white balance (R x0.88, B x1.12)", "bright_sky": "sky above the horizon towards white, road untouched",
    PAINT_REMOVED: "lane paint inpainted from the road around it",
}


def apply_edit(name: str, image: np.ndarray, horizon: float, paint_mask: np.ndarray | None = None) -> np.ndarray:
    """The edit ``name`` (a key of :data:`CONTRAST_KEEPING` or :data:`PAINT_REMOVED`) of ``image``."""
    if name == PAINT_REMOVED:
        if paint_mask is None:
            raise ValueError("paint_removed needs the photo's paint mask")
        return remove_paint(image, paint_mask)
    if name not in CONTRAST_KEEPING:
        raise ValueError(f"unknown counterfactual edit {name!r}; known: {', '.join((*CONTRAST_KEEPING, PAINT_REMOVED))}")
    return CONTRAST_KEEPING[name](image, float(horizon))


def edit_plan(photo_ids: Sequence[str], has_mask: Mapping[str, bool], per_photo: int = EDITS_PER_PHOTO
              ) -> list[tuple[str, str]]:
    """``(photo id, edit)`` for every counterfactual image: photo ``i`` gets the contrast-keeping
    edits ``(i * per_photo + k) % len(CONTRAST_KEEPING)`` for k < ``per_photo`` (so every edit is
    used about equally often), and :data:`PAINT_REMOVED` where it has a paint mask."""
    names = list(CONTRAST_KEEPING)
    if not 1 <= per_photo <= len(names):
        raise ValueError(f"per_photo must be in 1..{len(names)}, got {per_photo}")
    out = []
    for i, p in enumerate(photo_ids):
        out += [(p, names[(i * per_photo + k) % len(names)]) for k in range(per_photo)]
        if has_mask.get(p):
            out.append((p, PAINT_REMOVED))
    return out


def counterfactual_summary(base: Mapping[str, float], edited: Mapping[tuple[str, str], float],
                           tolerance: float = TOLERANCE) -> dict:
    """Per edit, how a score of the edited photo compares with the photo's own.

    Args:
        base: photo id -> the score of the photo as it is.
        edited: (photo id, edit) -> the score of the edited photo.
    Returns:
        ``{edit: {"n", "within" (share with |delta| <= tolerance), "lower" (share strictly lower),
        "higher", "mean_delta"}}`` in :data:`CONTRAST_KEEPING` order, then ``"contrast_kept"``
        (every contrast-keeping edit pooled) and :data:`PAINT_REMOVED` where present.
    """
    missing = [p for p, _ in edited if p not in base]
    if missing:
        raise ValueError(f"no score of the unedited photo {missing[0]!r}")

    def cell(keys):
        d = np.array([edited[k] - base[k[0]] for k in keys], np.float64)
        if not d.size:
            return None
        return {"n": int(d.size), "within": float(np.mean(np.abs(d) <= tolerance)), "lower": float(np.mean(d < 0)),
                "higher": float(np.mean(d > 0)), "mean_delta": float(d.mean())}

    out = {}
    for name in CONTRAST_KEEPING:
        c = cell([k for k in edited if k[1] == name])
        if c is not None:
            out[name] = c
    kept = cell([k for k in edited if k[1] in CONTRAST_KEEPING])
    if kept is not None:
        out["contrast_kept"] = kept
    removed = cell([k for k in edited if k[1] == PAINT_REMOVED])
    if removed is not None:
        out[PAINT_REMOVED] = removed
    return out
