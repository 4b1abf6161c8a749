"""Alignment metrics between model confidences and human confidences (docs/method.md, "Evaluation").

Pure functions over two 1-D arrays of one length: ``pred`` (the model's GCS or DPCS per image)
and ``human`` (the human confidence of the same images). Correlations come from
:mod:`scipy.stats`, errors and kappa from :mod:`sklearn.metrics`, intervals from
:func:`scipy.stats.bootstrap`.

* :func:`mean_ratio_accuracy` is the paper's "accuracy w.r.t. human": mean(pred) / mean(human)
  (5.7 / 8.6 = 66.28 % for GCS, 7.3 / 8.6 = 84.88 % for DPCS). It compares two averages only;
  a model that always answers the human mean scores 100 %. The per-image metrics beside it
  (MAE, RMSE, SRCC, PLCC, KRCC, ``within_1``, kappa) measure agreement image by image.

A metric that is not defined for the input (constant scores for a correlation, a zero human
mean, too few images) raises :class:`UndefinedMetric` with the reason, never returns NaN.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats
from sklearn.metrics import cohen_kappa_score, mean_absolute_error, root_mean_squared_error

#: Tolerance of ``within_1``: |pred - human| <= 1 + WITHIN_EPS (7.3 vs 8.3 is within 1).
WITHIN_EPS = 1e-9


class UndefinedMetric(ValueError):
    """The metric has no value for this input; ``str(e)`` is the reason, for the report."""


def _pair(pred, human) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64)
    h = np.asarray(human, dtype=np.float64)
    if p.ndim != 1 or p.shape != h.shape:
        raise ValueError(f"pred and human must be 1-D arrays of one length, got {p.shape} and {h.shape}")
    if not (np.isfinite(p).all() and np.isfinite(h).all()):
        raise ValueError("pred and human must be finite numbers")
    if p.size == 0:
        raise UndefinedMetric("no images")
    return p, h


def _constant(name: str, x: np.ndarray) -> str | None:
    if x.size and np.ptp(x) == 0:
        return f"{name} scores are constant (all {x[0]:g})"
    return None


def _check_correlation(p: np.ndarray, h: np.ndarray) -> None:
    if p.size < 2:
        raise UndefinedMetric(f"needs at least 2 images, got {p.size}")
    reason = _constant("model", p) or _constant("human", h)
    if reason:
        raise UndefinedMetric(f"{reason}; a correlation is undefined")


# --------------------------------------------------------------------------- the paper's
def mean_ratio_accuracy(pred, human) -> float:
    """mean(pred) / mean(human): the paper's "accuracy w.r.t. human" (a ratio of averages)."""
    p, h = _pair(pred, human)
    mean_h = float(h.mean())
    if mean_h == 0.0:
        raise UndefinedMetric("the mean human confidence is 0")
    return float(p.mean()) / mean_h


# --------------------------------------------------------------------------- per image
def mae(pred, human) -> float:
    """Mean absolute error |pred - human| over images (confidence points)."""
    p, h = _pair(pred, human)
    return float(mean_absolute_error(h, p))


def rmse(pred, human) -> float:
    """Root mean squared error over images (confidence points)."""
    p, h = _pair(pred, human)
    return float(root_mean_squared_error(h, p))


def bias(pred, human) -> float:
    """Mean signed error mean(pred - human): > 0 when the model over-rates."""
    p, h = _pair(pred, human)
    return float((p - h).mean())


def within_1(pred, human) -> float:
    """Share of images with |pred - human| <= 1 (in [0, 1])."""
    p, h = _pair(pred, human)
    return float(np.mean(np.abs(p - h) <= 1.0 + WITHIN_EPS))


def srcc(pred, human) -> float:
    """Spearman rank correlation (scipy.stats.spearmanr)."""
    p, h = _pair(pred, human)
    _check_correlation(p, h)
    return float(stats.spearmanr(p, h).statistic)


def srcc_or_none(pred, human) -> float | None:
    """:func:`srcc`, or None where it is undefined (a constant side, fewer than 2 images)."""
    try:
        return srcc(pred, human)
    except UndefinedMetric:
        return None


def median_answer_mae(labels) -> float:
    """The MAE of always answering the median label: what a model that ignores the image reaches."""
    y = np.asarray(labels, np.float64)
    return float(np.abs(y - np.median(y)).mean())


def plcc(pred, human) -> float:
    """Pearson linear correlation (scipy.stats.pearsonr)."""
    p, h = _pair(pred, human)
    _check_correlation(p, h)
    return float(stats.pearsonr(p, h).statistic)


def plcc_or_none(pred, human) -> float | None:
    """:func:`plcc`, or None where it is undefined (a constant side, fewer than 2 images)."""
    try:
        return plcc(pred, human)
    except UndefinedMetric:
        return None


def krcc(pred, human) -> float:
    """Kendall rank correlation, tau-b (scipy.stats.kendalltau)."""
    p, h = _pair(pred, human)
    _check_correlation(p, h)
    return float(stats.kendalltau(p, h).statistic)


def round_half_up(x) -> np.ndarray:
    """Round to integers with halves up (7.5 -> 8, 8.5 -> 9), as :func:`confidence.lane_score`."""
    return np.floor(np.asarray(x, dtype=np.float64) + 0.5).astype(np.int64)


def quadratic_kappa(pred, human) -> float:
    """Quadratic-weighted Cohen's kappa of the rounded scores (sklearn.metrics.cohen_kappa_score).

    The label set is every integer from min(0, lowest) to max(10, highest), so the quadratic
    weights are (i - j)^2 in confidence points, not in positions among the observed values.
    """
    p, h = _pair(pred, human)
    rp, rh = round_half_up(p), round_half_up(h)
    lo = min(0, int(rp.min()), int(rh.min()))
    hi = max(10, int(rp.max()), int(rh.max()))
    if np.ptp(rp) == 0 and np.ptp(rh) == 0 and rp[0] == rh[0]:
        raise UndefinedMetric(f"model and human rounded scores are all {rp[0]}; kappa is 0/0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        value = cohen_kappa_score(rh, rp, labels=np.arange(lo, hi + 1), weights="quadratic")
    if not np.isfinite(value):
        raise UndefinedMetric("kappa is 0/0 (no variation in the expected agreement)")
    return float(value)


# --------------------------------------------------------------------------- intervals
def _srcc_statistic(p, h, axis=-1):
    # Spearman = Pearson of the (average-tie) ranks; vectorised over bootstrap resamples.
    return stats.pearsonr(stats.rankdata(p, axis=axis), stats.rankdata(h, axis=axis), axis=axis).statistic


def _mae_statistic(p, h, axis=-1):
    # sklearn's column-wise MAE: images along axis 0, one column per resample.
    p, h = np.moveaxis(np.asarray(p), axis, 0), np.moveaxis(np.asarray(h), axis, 0)
    if p.ndim == 1:
        return mean_absolute_error(h, p)
    shape = p.shape[1:]
    out = mean_absolute_error(h.reshape(len(h), -1), p.reshape(len(p), -1), multioutput="raw_values")
    return out.reshape(shape)


_STATISTICS = {"srcc": _srcc_statistic, "mae": _mae_statistic}


def bootstrap_ci(
    metric: str, pred, human, *, n_resamples: int = 1000, confidence_level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Paired percentile-bootstrap interval of ``metric`` (``"srcc"`` or ``"mae"``) over images.

    Images are resampled with replacement (scipy.stats.bootstrap, ``paired=True``). The
    percentile method is used because BCa's jackknife costs O(n^2) on tens of thousands of images.
    """
    if metric not in _STATISTICS:
        raise ValueError(f"metric must be one of {tuple(_STATISTICS)}, got {metric!r}")
    p, h = _pair(pred, human)
    if metric == "srcc":
        _check_correlation(p, h)
    elif p.size < 2:
        raise UndefinedMetric(f"needs at least 2 images, got {p.size}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # constant resamples: ConstantInputWarning, checked below
        res = stats.bootstrap(
            (p, h), _STATISTICS[metric], paired=True, vectorized=True, n_resamples=n_resamples,
            batch=max(1, min(n_resamples, 2_000_000 // max(p.size, 1))),
            confidence_level=confidence_level, method="percentile", rng=np.random.default_rng(seed),
        )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        n_bad = int(np.count_nonzero(~np.isfinite(res.bootstrap_distribution)))
        raise UndefinedMetric(f"{n_bad} of {n_resamples} bootstrap resamples have constant scores; "
                              "the interval is undefined")
    return lo, hi
