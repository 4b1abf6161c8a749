"""The tower's linear probe: pooled features, the ridge fit, its file, and its column in the factor table."""

from __future__ import annotations

import numpy as np
import pytest

from cleanmap_train.evaluation.factor_table import factor_table, factor_table_markdown
from cleanmap_train.evaluation.linear_probe import LinearProbe, fit_linear_probe, pooled_features


def test_pooled_features_are_the_global_and_quadrant_means():
    grid = np.arange(16, dtype=np.float32).reshape(1, 16, 1)  # a 4x4 grid, one channel, raster order
    f = pooled_features(grid)
    assert f.shape == (1, 5)
    # global 7.5; quadrants: top-left (0,1,4,5) 2.5, top-right 4.5, bottom-left 10.5, bottom-right 12.5
    assert f[0].tolist() == [7.5, 2.5, 4.5, 10.5, 12.5]
    with pytest.raises(ValueError, match="not a square grid"):
        pooled_features(np.zeros((1, 6, 2)))


def test_fit_recovers_a_linear_label_and_survives_its_file(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 8))
    y = np.clip(np.round(5 + 2 * x[:, 0] - x[:, 3]), 0, 10)
    labels = {"blur_day": y, "occlusion": np.where(np.arange(200) % 4 == 0, np.nan, y), "fog": np.zeros(200)}
    probe = fit_linear_probe(x, labels)
    assert sorted(probe.coef) == ["blur_day", "occlusion"]  # a constant label has nothing to regress on
    assert probe.train_rows == {"blur_day": 200, "occlusion": 150}
    pred = probe.predict(x)["blur_day"]
    assert np.corrcoef(pred, y)[0, 1] > 0.97
    path = probe.save(tmp_path / "linear_probe.safetensors")
    again = LinearProbe.load(path)
    assert again.train_rows == probe.train_rows and again.alpha == probe.alpha
    np.testing.assert_allclose(again.predict(x)["occlusion"], probe.predict(x)["occlusion"], rtol=1e-5, atol=1e-4)


def test_factor_table_puts_the_probe_beside_the_model():
    labels = [{"id": str(i), "blur_day": i % 11} for i in range(22)]
    # the model's E[S] is the label itself (one-hot); the probe ranks the images backwards
    rows = [{"id": r["id"], "dpcs": 5.0, "distributions": {"blur_day": np.eye(11)[r["blur_day"]].tolist()}}
            for r in labels]
    probe = {"blur_day": {r["id"]: 10.0 - r["blur_day"] for r in labels}}
    table = factor_table(rows, labels, factor_keys=["blur_day"], probe=probe, n_resamples=50)
    e = table["factors"]["blur_day"]
    assert e["srcc"] == pytest.approx(1.0) and e["probe"]["srcc"] == pytest.approx(-1.0)
    assert e["at_or_above_probe"] is True and e["probe"]["n"] == 22
    md = factor_table_markdown(table)
    assert "linear probe SRCC (MAE)" in md and "| -1.00 (" in md
