"""Model DPCS against the DPCS of the same images' labels (cleanmap_train.evaluation.oracle)."""

import datasets
import numpy as np
import pytest

from cleanmap_train.data.labels import label_confidences
from cleanmap_train.evaluation import oracle_dpcs_agreement
from cleanmap_train.factors import FACTOR_KEYS


def _labelled(visibility):
    cols = {k: [0] * len(visibility) for k in FACTOR_KEYS}
    cols["visibility"] = list(visibility)
    return datasets.Dataset.from_dict({"id": [f"r{i}" for i in range(len(visibility))], **cols})


def test_joins_on_id_and_leaves_out_errors_and_unknown_ids():
    ds = _labelled([2, 5, 9])
    oracle = label_confidences(ds, factor_set="all")["dpcs"]
    offsets = np.array([1.0, -1.0, 0.5])
    rows = [{"id": f"r{i}", "dpcs": float(oracle[i] + offsets[i])} for i in (2, 0, 1)]
    rows += [{"id": "r1", "error": "r1.png: cannot read image"}, {"id": "elsewhere", "dpcs": 3.0}]
    out = oracle_dpcs_agreement(ds, rows, "all", "paper")
    assert out["n"] == 3
    assert out["mae"] == pytest.approx(2.5 / 3)
    assert out["srcc"] == pytest.approx(1.0)  # the offsets keep the label order
    pred = oracle + offsets
    assert out["plcc"] == pytest.approx(float(np.corrcoef(pred, oracle)[0, 1]))
    assert out["mean_model_dpcs"] == pytest.approx(float(pred.mean()))
    assert out["mean_oracle_dpcs"] == pytest.approx(float(oracle.mean()))


def test_an_undefined_metric_is_null_with_its_reason():
    ds = _labelled([4, 4])
    oracle = label_confidences(ds, factor_set="all")["dpcs"]
    rows = [{"id": "r0", "dpcs": 1.0}, {"id": "r1", "dpcs": 2.0}]
    out = oracle_dpcs_agreement(ds, rows, "all", "paper")
    assert out["srcc"] is None and out["plcc"] is None
    assert out["srcc_undefined"] == f"human scores are constant (all {oracle[0]:g}); a correlation is undefined"
    assert out["mae"] == pytest.approx(float(np.mean(np.abs(np.array([1.0, 2.0]) - oracle))))
