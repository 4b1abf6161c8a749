"""Confidence-driven selection of local maps (SPEC section 8).

Plain functions over the local maps' confidences (0-10):

- :func:`select_all`: the paper's Baseline (fuse every local map);
- :func:`select_top_k`: Seq1 / Seq3 / Seq5 (the k most confident maps);
- :func:`select_top_k_in_band`: the paper's rule, the top-k inside ``[C_best - f*C_best, C_best]``;
- :func:`filter_images`: the MiniGPT row, keep only the images (and their lane points) whose
  confidence is at least a threshold (7.0 in the paper).

Ranking is by confidence, highest first; ties keep input order (a stable sort), so the result
is deterministic. With a best confidence of 0 the band is ``[0, 0]``: every map scored 0 is in it.

:class:`SelectionPolicy` combines them (image threshold first, then the band, then top-k) and
:data:`POLICIES` names the rows of the paper's table.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .maps import CONFIDENCE_MAX, CONFIDENCE_MIN, LocalMap

#: Relative tolerance when testing band membership, so that ``C_best * 0.9`` itself is inside.
BAND_TOLERANCE = 1e-9


def _confidences(values) -> np.ndarray:
    c = np.asarray(values, dtype=np.float64).reshape(-1)
    for i, v in enumerate(c):
        if not np.isfinite(v) or v < CONFIDENCE_MIN or v > CONFIDENCE_MAX:
            raise ValueError(f"confidence of local map {i} is {float(v)!r}, outside [{CONFIDENCE_MIN:g}, {CONFIDENCE_MAX:g}]")
    return c


def rank_by_confidence(confidences: Sequence[float]) -> np.ndarray:
    """Indices of the maps, most confident first; ties keep input order."""
    c = _confidences(confidences)
    return np.argsort(-c, kind="stable")


def select_all(confidences: Sequence[float]) -> np.ndarray:
    """Baseline: every map (ranked)."""
    return rank_by_confidence(confidences)


def select_top_k(confidences: Sequence[float], k: int) -> np.ndarray:
    """Seq-k: the ``k`` most confident maps (all of them when there are fewer than ``k``)."""
    if k < 1:
        raise ValueError(f"top-k needs k >= 1, got {k}")
    return rank_by_confidence(confidences)[:k]


def select_in_band(confidences: Sequence[float], fraction: float = 0.1) -> np.ndarray:
    """The maps whose confidence lies in ``[C_best - fraction * C_best, C_best]`` (ranked)."""
    if not 0 <= fraction <= 1:
        raise ValueError(f"band fraction must be in [0, 1], got {fraction}")
    c = _confidences(confidences)
    order = rank_by_confidence(c)
    if len(c) == 0:
        return order
    best = c[order[0]]
    low = best - fraction * best
    return order[c[order] >= low - BAND_TOLERANCE * max(best, 1.0)]


def select_top_k_in_band(confidences: Sequence[float], k: int | None = None, fraction: float = 0.1) -> np.ndarray:
    """The paper's rule: the top ``k`` maps inside the band (all of the band when ``k`` is None)."""
    inside = select_in_band(confidences, fraction)
    if k is None:
        return inside
    if k < 1:
        raise ValueError(f"top-k needs k >= 1, got {k}")
    return inside[:k]


def filter_images(local_map: LocalMap, threshold: float = 7.0) -> LocalMap | None:
    """Keep only the points of images with confidence ``>= threshold``; ``None`` if none is left."""
    keep = local_map.point_confidences() >= threshold
    if not keep.any():
        return None
    return local_map.subset(keep)


@dataclass(frozen=True)
class SelectionPolicy:
    """A selection rule: optional image threshold, then optional band, then optional top-k.

    Maps are ranked by their confidence (mean over *all* their images, as uploaded) even when an
    image threshold removed some of their points.
    """

    name: str
    top_k: int | None = None
    band_fraction: float | None = None
    image_threshold: float | None = None

    def __post_init__(self):
        if self.top_k is not None and self.top_k < 1:
            raise ValueError(f"policy {self.name}: top_k must be >= 1, got {self.top_k}")
        if self.band_fraction is not None and not 0 <= self.band_fraction <= 1:
            raise ValueError(f"policy {self.name}: band fraction must be in [0, 1], got {self.band_fraction}")
        if self.image_threshold is not None and not CONFIDENCE_MIN <= self.image_threshold <= CONFIDENCE_MAX:
            raise ValueError(f"policy {self.name}: image threshold must be in [0, 10], got {self.image_threshold}")

    def select_indices(self, confidences: Sequence[float]) -> np.ndarray:
        """Indices chosen by the band / top-k part of the rule (ranked)."""
        if self.band_fraction is not None:
            return select_top_k_in_band(confidences, self.top_k, self.band_fraction)
        if self.top_k is not None:
            return select_top_k(confidences, self.top_k)
        return select_all(confidences)

    def select(self, local_maps: Sequence[LocalMap]) -> list[LocalMap]:
        """The local maps to fuse (possibly with points removed by the image threshold)."""
        maps = list(local_maps)
        if self.image_threshold is not None:
            maps = [m for m in (filter_images(m, self.image_threshold) for m in maps) if m is not None]
        if not maps:
            return []
        return [maps[i] for i in self.select_indices([m.confidence for m in maps])]

    def describe(self) -> str:
        parts = []
        if self.image_threshold is not None:
            parts.append(f"images with confidence >= {self.image_threshold:g}")
        if self.band_fraction is not None:
            parts.append(f"maps within {self.band_fraction:g} * C_best of the best")
        if self.top_k is not None:
            parts.append(f"top {self.top_k} by confidence")
        return ", ".join(parts) or "all local maps"


#: The rows of the paper's table (SPEC section 8) plus the band rule on its own.
POLICIES: dict[str, SelectionPolicy] = {
    "baseline": SelectionPolicy("baseline"),
    "seq1": SelectionPolicy("seq1", top_k=1),
    "seq3": SelectionPolicy("seq3", top_k=3),
    "seq5": SelectionPolicy("seq5", top_k=5),
    "band": SelectionPolicy("band", band_fraction=0.1),
    "threshold": SelectionPolicy("threshold", image_threshold=7.0),
}


def parse_policy(text: str) -> SelectionPolicy:
    """A policy by name (:data:`POLICIES`) or as ``k=3,band=0.1,threshold=7`` (any subset)."""
    text = text.strip()
    if text in POLICIES:
        return POLICIES[text]
    if "=" not in text:
        raise ValueError(f"unknown policy {text!r}: use one of {', '.join(POLICIES)} or k=..,band=..,threshold=..")
    kwargs: dict = {}
    names = {"k": "top_k", "band": "band_fraction", "threshold": "image_threshold"}
    for part in text.split(","):
        key, _, value = part.partition("=")
        key = key.strip()
        if key not in names:
            raise ValueError(f"policy {text!r}: unknown key {key!r} (known: {', '.join(names)})")
        try:
            kwargs[names[key]] = int(value) if key == "k" else float(value)
        except ValueError:
            raise ValueError(f"policy {text!r}: {key} needs a number, got {value!r}") from None
    return SelectionPolicy(text, **kwargs)
