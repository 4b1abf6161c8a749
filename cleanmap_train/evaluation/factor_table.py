"""What a scorer learned, factor by factor, on labelled held-out images (docs/method.md, "Evaluation").

For every scored factor f, E[S_f] is the expected value of the answer distribution that
``cleanmap score`` writes (stored orientation, before VACW), compared with the label:

* ``srcc``: Spearman rank correlation with a paired percentile-bootstrap interval;
* ``mae``: mean |E[S_f] - label|, beside ``mae_median``: the error of always answering the
  median label, which a model that ignores the image reaches. A factor is *learned* when
  its MAE is below that reference.

Lane clarity as DPCS uses it (the paper's S_L = round(10 C_L), docs/method.md, "Lane clarity C_L
and S_L") is compared with the visibility label once per C_L route given (raw logit, log-odds),
and the model's DPCS with the label DPCS over the same factors (the generator's labels through
the paper's formula).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..confidence import expected_score
from ..factors import NUM_ANSWERS, VISIBILITY_KEY
from . import metrics as M


def _labels(dataset_or_rows, keys: Sequence[str]) -> dict[str, dict[str, float]]:
    """``{id: {factor: label}}`` from a ``datasets.Dataset`` or row dicts (null labels skipped)."""
    if hasattr(dataset_or_rows, "select_columns"):
        cols = dataset_or_rows.select_columns(["id", *[k for k in keys if k in dataset_or_rows.column_names]])
        rows = cols.to_list()
    else:
        rows = list(dataset_or_rows)
    out = {}
    for r in rows:
        out[str(r["id"])] = {k: float(r[k]) for k in keys if r.get(k) is not None}
    return out


def _interval(metric: str, pred: np.ndarray, ref: np.ndarray, n_resamples: int, seed: int) -> list[float] | None:
    try:
        return list(M.bootstrap_ci(metric, pred, ref, n_resamples=n_resamples, seed=seed))
    except M.UndefinedMetric:
        return None


def compare(pred, ref, *, n_resamples: int = 1000, seed: int = 0) -> dict:
    """SRCC [interval], MAE and the median-answer MAE of one prediction array against its labels."""
    pred, ref = np.asarray(pred, np.float64), np.asarray(ref, np.float64)
    if pred.size == 0:
        raise ValueError("no image has both a prediction and a label")
    return {"n": int(pred.size), "srcc": M.srcc_or_none(pred, ref), "srcc_ci": _interval("srcc", pred, ref, n_resamples, seed),
            "mae": M.mae(pred, ref), "mae_median": M.median_answer_mae(ref),
            "mean_pred": float(pred.mean()), "mean_label": float(ref.mean())}


def factor_table(pred_rows: Sequence[Mapping], labelled, *, factor_keys: Sequence[str],
                 c_l_routes: Mapping[str, Sequence[Mapping]] | None = None,
                 label_dpcs: Mapping[str, float] | None = None,
                 probe: Mapping[str, Mapping[str, float]] | None = None,
                 n_resamples: int = 1000, seed: int = 0) -> dict:
    """Per-factor learning figures of ``cleanmap score`` rows against labels.

    Args:
        pred_rows: rows with ``id``, ``distributions`` (factor -> 11 probabilities, stored
            orientation) and ``dpcs``; rows with an ``error`` are skipped.
        labelled: the labelled images (a ``datasets.Dataset`` or rows with ``id`` + factor columns).
        factor_keys: the scored factors.
        c_l_routes: route name -> rows (``id``, ``c_l``) scored with that C_L route; each gives
            an ``s_l[route]`` entry comparing round(10 C_L) with the visibility label.
        label_dpcs: ``{id: label DPCS}``; gives the ``dpcs`` entry.
        probe: ``{factor: {id: prediction}}`` of the tower's linear probe
            (:mod:`.linear_probe`); gives each factor a ``probe`` entry (its SRCC and MAE on the
            same images) and ``at_or_above_probe``.
    Returns:
        ``{"factors": {key: compare(...)}, "s_l": {route: ...}, "dpcs": ..., "n_images": int}``.
    """
    labels = _labels(labelled, list(factor_keys))
    rows = [r for r in pred_rows if not r.get("error") and str(r["id"]) in labels]
    if not rows:
        raise ValueError("no scored row has an id of the labelled images")
    out: dict = {"n_images": len(rows), "factors": {}, "s_l": {}}
    for k in factor_keys:
        pairs = [(r, labels[str(r["id"])][k]) for r in rows if k in labels[str(r["id"])]]
        probs = np.array([r["distributions"][k] for r, _ in pairs], np.float64).reshape(-1, NUM_ANSWERS)
        out["factors"][k] = compare(expected_score(probs), [v for _, v in pairs], n_resamples=n_resamples, seed=seed)
        if probe is not None and k in probe:
            got = [(probe[k][str(r["id"])], v) for r, v in pairs if str(r["id"]) in probe[k]]
            entry = compare([p for p, _ in got], [v for _, v in got], n_resamples=n_resamples, seed=seed)
            out["factors"][k]["probe"] = {x: entry[x] for x in ("n", "srcc", "srcc_ci", "mae")}
            model_srcc = out["factors"][k]["srcc"]
            out["factors"][k]["at_or_above_probe"] = (None if model_srcc is None or entry["srcc"] is None
                                                      else bool(model_srcc >= entry["srcc"]))
    for route, route_rows in (c_l_routes or {}).items():
        pairs = [(10.0 * float(r["c_l"]), labels[str(r["id"])][VISIBILITY_KEY]) for r in route_rows
                 if not r.get("error") and str(r["id"]) in labels and VISIBILITY_KEY in labels[str(r["id"])]]
        c = np.array([p for p, _ in pairs])
        entry = compare(np.floor(c + 0.5), [v for _, v in pairs], n_resamples=n_resamples, seed=seed)
        entry["c_l_range"] = [float(c.min() / 10), float(c.max() / 10)]
        out["s_l"][route] = entry
    if label_dpcs is not None:
        pairs = [(float(r["dpcs"]), float(label_dpcs[str(r["id"])])) for r in rows
                 if str(r["id"]) in label_dpcs and np.isfinite(label_dpcs[str(r["id"])])]
        out["dpcs"] = compare([p for p, _ in pairs], [v for _, v in pairs], n_resamples=n_resamples, seed=seed)
    return out


def _f(x, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _ci(ci) -> str:
    return "" if not ci else f" [{ci[0]:.2f}, {ci[1]:.2f}]"


def factor_table_markdown(table: dict) -> str:
    """The table as Markdown: one row per factor, then S_L per route and DPCS."""
    probe = any("probe" in e for e in table["factors"].values())
    extra = " linear probe SRCC (MAE) |" if probe else ""
    lines = ["| | n | SRCC [95% CI] | MAE of E[S] | MAE of the median answer | learned |" + extra,
             "|---|---|---|---|---|---|" + ("---|" if probe else "")]
    for k, e in table["factors"].items():
        learned = "yes" if e["mae"] < e["mae_median"] else "no"
        p = e.get("probe")
        tail = (f" {_f(p['srcc'])} ({_f(p['mae'])}) |" if p else " - |") if probe else ""
        lines.append(f"| {k} | {e['n']} | {_f(e['srcc'])}{_ci(e['srcc_ci'])} | {_f(e['mae'])} | "
                     f"{_f(e['mae_median'])} | {learned} |" + tail)
    dash = " - |" if probe else ""
    for route, e in table.get("s_l", {}).items():
        lines.append(f"| S_L = round(10 C_L), {route} C_L | {e['n']} | {_f(e['srcc'])}{_ci(e['srcc_ci'])} | "
                     f"{_f(e['mae'])} | {_f(e['mae_median'])} | {'yes' if e['mae'] < e['mae_median'] else 'no'} |" + dash)
    if "dpcs" in table:
        e = table["dpcs"]
        lines.append(f"| DPCS vs label DPCS | {e['n']} | {_f(e['srcc'])}{_ci(e['srcc_ci'])} | {_f(e['mae'])} | "
                     f"{_f(e['mae_median'])} | {'yes' if e['mae'] < e['mae_median'] else 'no'} |" + dash)
    return "\n".join(lines)
