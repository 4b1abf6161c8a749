"""A linear probe of the frozen tower: the baseline beside every factor table (docs/method.md, "Evaluation").

The scorer reads each factor through the projector, the prompts and the LLM. A ridge regression
fitted directly on the training images' pooled tower features shows what the tower alone makes
readable: a model below its own probe loses information between the tower and the answer.

Features (:func:`pooled_features`): the tower's token grid (B, g*g, C) averaged globally and over
a 2x2 grid, concatenated (B, 5C), the same from a training feature cache or from a tower pass on
held-out images. One scikit-learn ``RidgeCV`` per factor (alphas 10^-1..10^4, efficient
leave-one-out), fitted on the rows whose label is not null. Stored as safetensors
(``linear_probe.safetensors``: per factor its coefficients, intercept, alpha; the training rows'
count in the metadata), so it never needs unpickling. :meth:`LinearProbe.load` checks what it reads
(every factor's two tensors, their shapes, finite values, one feature width, the metadata) and
refuses a tampered file with one :class:`ProbeFileError` line naming it, before any image is scored.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..jsonl import JsonError, parse_json

PROBE_NAME = "linear_probe.safetensors"
ALPHAS = tuple(float(a) for a in np.logspace(-1, 4, 11))


def pooled_features(tokens: np.ndarray) -> np.ndarray:
    """(B, g*g, C) token grid (raster order) -> (B, 5C): global mean, then the 2x2 grid's means.

    A grid of odd side is cut to the even side below it for the 2x2 part (a 1x1 grid repeats the
    global mean)."""
    tokens = np.asarray(tokens, dtype=np.float32)
    b, n, c = tokens.shape
    g = math.isqrt(n)
    if g * g != n:
        raise ValueError(f"linear probe: {n} tokens are not a square grid")
    grid = tokens.reshape(b, g, g, c)
    parts = [grid.mean(axis=(1, 2))]
    h = max(1, g // 2)
    for i in range(2):
        for j in range(2):
            cell = grid[:, i * h:(i + 1) * h, j * h:(j + 1) * h] if g >= 2 else grid
            parts.append(cell.mean(axis=(1, 2)))
    return np.concatenate(parts, axis=1)


class ProbeFileError(ValueError):
    """A ``linear_probe.safetensors`` that cannot be used; the message names the file."""


@dataclass
class LinearProbe:
    """Per factor a ridge regression over :func:`pooled_features`: ``coef`` (F,), ``intercept``, ``alpha``."""

    coef: dict[str, np.ndarray]
    intercept: dict[str, float]
    alpha: dict[str, float]
    train_rows: dict[str, int]

    def predict(self, features: np.ndarray) -> dict[str, np.ndarray]:
        """(B, F) pooled features -> {factor: (B,) predicted label}."""
        return {k: features @ w + self.intercept[k] for k, w in self.coef.items()}

    def save(self, path: str | Path) -> Path:
        from safetensors.numpy import save_file

        from ..atomic import atomic_path

        tensors = {f"{k}.coef": v.astype(np.float32) for k, v in self.coef.items()}
        tensors.update({f"{k}.intercept_alpha": np.array([self.intercept[k], self.alpha[k]], np.float64)
                        for k in self.coef})
        with atomic_path(path) as tmp:
            save_file(tensors, str(tmp), metadata={"train_rows": json.dumps(self.train_rows)})
        return Path(path)

    @property
    def n_features(self) -> int:
        """The pooled-feature width F the probe reads (5 x the tower's channels)."""
        return len(next(iter(self.coef.values())))

    @classmethod
    def load(cls, path: str | Path) -> LinearProbe:
        """Read a probe file; :class:`ProbeFileError` ``"{path}: ..."`` for a file that is not one
        (unreadable, a factor without its coefficients or intercept, a wrong shape, a value that is
        not finite, factors of different feature widths, malformed metadata)."""
        from safetensors import SafetensorError, safe_open

        from ..paths import open_regular

        try:
            open_regular(path, what="probe file").close()
            with safe_open(str(path), framework="np") as f:
                meta = f.metadata() or {}
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except (OSError, SafetensorError, ValueError) as e:
            raise ProbeFileError(f"{path}: not a readable linear probe ({' '.join(str(e).split())[:200]})") from None
        try:
            rows = parse_json(meta.get("train_rows", "{}"))
        except JsonError as e:
            raise ProbeFileError(f"{path}: metadata train_rows is {e.problem}") from None
        if not isinstance(rows, dict) or not all(isinstance(v, int) and not isinstance(v, bool) for v in rows.values()):
            raise ProbeFileError(f"{path}: metadata train_rows must map factors to row counts")
        keys = sorted({k.rsplit(".", 1)[0] for k in tensors})
        if not keys:
            raise ProbeFileError(f"{path}: holds no factor")
        coef, ia = {}, {}
        for k in keys:
            c, i = tensors.get(f"{k}.coef"), tensors.get(f"{k}.intercept_alpha")
            if c is None or i is None:
                raise ProbeFileError(f"{path}: factor {k!r} lacks {k}.coef or {k}.intercept_alpha")
            if c.ndim != 1 or c.size == 0 or i.shape != (2,):
                raise ProbeFileError(f"{path}: factor {k!r}: coef of shape {c.shape} and intercept_alpha of shape "
                                     f"{i.shape} (expected (F,) and (2,))")
            if not (np.isfinite(c).all() and np.isfinite(i).all()):
                raise ProbeFileError(f"{path}: factor {k!r} holds values that are not finite (NaN or infinity)")
            coef[k], ia[k] = c.astype(np.float64), i
        widths = sorted({len(c) for c in coef.values()})
        if len(widths) > 1:
            raise ProbeFileError(f"{path}: the factors read features of different widths {widths}")
        return cls(coef, {k: float(v[0]) for k, v in ia.items()}, {k: float(v[1]) for k, v in ia.items()},
                   {k: int(rows.get(k, 0)) for k in keys})


def fit_linear_probe(features: np.ndarray, labels: Mapping[str, np.ndarray]) -> LinearProbe:
    """One ``RidgeCV`` per factor on (rows, F) ``features`` and ``labels[factor]`` (rows,), NaN = null."""
    from sklearn.linear_model import RidgeCV

    coef, intercept, alpha, rows = {}, {}, {}, {}
    for key, y in labels.items():
        y = np.asarray(y, dtype=np.float64)
        ok = ~np.isnan(y)
        if ok.sum() < 3 or np.unique(y[ok]).size < 2:
            continue  # nothing to regress on
        r = RidgeCV(alphas=ALPHAS).fit(features[ok], y[ok])
        coef[key], intercept[key], alpha[key], rows[key] = r.coef_.copy(), float(r.intercept_), float(r.alpha_), int(ok.sum())
    return LinearProbe(coef, intercept, alpha, rows)
