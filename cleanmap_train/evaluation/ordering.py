"""Pairwise ordering of a clarity measure between clear and degraded images (pure functions;
docs/method.md, "Evaluation").

A measure of lane visibility (the scorer's S_L, CleanMAP CVPR-W 2025, or any generic image
measure) should rate a clear photo above one taken in night, rain, fog, glare or snow. Over a
set of pairs, a pair is *ordered* when the clear image's value is strictly higher, *tied* when
equal and *reversed* otherwise: ``share_ordered`` = ordered / pairs (a tie is not an ordering)
and ``concordance`` = (ordered + tied / 2) / pairs, the usual rank statistic (the AUC of telling
the clear images from the degraded ones).

:func:`measured_order` orders pairs by a measured reference instead (the visibility measured at
the photo's lane paint, :mod:`cleanmap_train.data.copy_labels`): only pairs whose references
differ by at least :data:`MEASURED_MARGIN` count, and the image measured clearer should score higher.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


def _counts(diff: np.ndarray) -> dict:
    n = int(diff.size)
    ordered, tied = int((diff > 0).sum()), int((diff == 0).sum())
    return {"n_pairs": n, "ordered": ordered, "tied": tied, "reversed": n - ordered - tied,
            "share_ordered": ordered / n if n else None, "share_tied": tied / n if n else None,
            "concordance": (ordered + 0.5 * tied) / n if n else None}


def pairwise_order(clear: Sequence[float], degraded: Sequence[float]) -> dict:
    """Counts over all ``len(clear) x len(degraded)`` pairs (clear value minus degraded value)."""
    c, d = np.asarray(clear, float).reshape(-1, 1), np.asarray(degraded, float).reshape(1, -1)
    return _counts((c - d).ravel())


def same_photo_order(pairs: Iterable[tuple[float, float]]) -> dict:
    """Counts over matched (clear value, degraded value) pairs."""
    p = np.asarray(list(pairs), float).reshape(-1, 2)
    return _counts(p[:, 0] - p[:, 1])


#: Two images of one photo form a pair of the measured check only when their measured
#: visibilities differ by at least this (S_L points): a smaller difference is no ordering to get right.
MEASURED_MARGIN = 2.0


def measured_order(pairs: Iterable[tuple[float, float, float, float]], margin: float = MEASURED_MARGIN) -> dict:
    """Counts over pairs ``(reference a, value a, reference b, value b)`` whose references differ
    by at least ``margin``: a pair is ordered when the image with the higher reference has the
    strictly higher value. Adds ``n_below_margin``, the pairs left out."""
    p = np.asarray(list(pairs), float).reshape(-1, 4)
    dref = p[:, 0] - p[:, 2]
    keep = np.abs(dref) >= margin
    out = _counts(np.sign(dref[keep]) * (p[keep, 1] - p[keep, 3]))
    out["n_below_margin"] = int((~keep).sum())
    return out
