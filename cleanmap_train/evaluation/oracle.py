"""Model DPCS against the oracle: the DPCS of the same images' labels (docs/method.md, "Evaluation").

On labelled data (the synthetic generator's, or any dataset with factor columns) the labels give
each image a DPCS by the paper's formula over the scored factors; :func:`oracle_dpcs_agreement`
compares the model's DPCS with it image by image (SRCC, PLCC, MAE), the same comparison a
perfect scorer of those labels would win outright.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from . import metrics as M


def oracle_dpcs_agreement(labelled, pred_rows: Iterable[Mapping], factor_set, variant: str) -> dict:
    """Model DPCS (``pred_rows``: ``cleanmap score`` rows) against the label-derived DPCS of
    ``labelled`` (a dataset with ``id`` and factor columns), joined on ``id``.

    Error rows, ids not in ``labelled`` and images whose labels give no DPCS are left out. Returns
    ``n``, the two means and ``srcc`` / ``plcc`` / ``mae`` (None, with ``<name>_undefined`` giving
    the reason, where the metric is undefined).
    """
    from ..data.labels import label_confidences

    oracle = label_confidences(labelled, factor_set=factor_set, variant=variant)["dpcs"]
    by_id = {str(i): k for k, i in enumerate(labelled.select_columns(["id"])["id"])}
    pairs = [(r["dpcs"], oracle[by_id[str(r["id"])]]) for r in pred_rows
             if not r.get("error") and str(r["id"]) in by_id and not np.isnan(oracle[by_id[str(r["id"])]])]
    pred = np.array([p for p, _ in pairs], np.float64)
    ref = np.array([o for _, o in pairs], np.float64)
    out = {"n": len(pairs), "mean_model_dpcs": float(pred.mean()), "mean_oracle_dpcs": float(ref.mean())}
    for name, fn in (("srcc", M.srcc), ("plcc", M.plcc), ("mae", M.mae)):
        try:
            out[name] = float(fn(pred, ref))
        except M.UndefinedMetric as e:
            out[name] = None
            out[f"{name}_undefined"] = str(e)
    return out
