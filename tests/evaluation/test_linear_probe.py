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


def _probe_file(tmp_path, tensors: dict, train_rows: str = '{"blur_day": 3}'):
    from safetensors.numpy import save_file

    path = tmp_path / "linear_probe.safetensors"
    save_file(tensors, str(path), metadata={"train_rows": train_rows})
    return path


GOOD = {"blur_day.coef": np.ones(5, np.float32), "blur_day.intercept_alpha": np.array([1.0, 10.0])}


@pytest.mark.parametrize(("tensors", "train_rows", "says"), [
    ({"blur_day.coef": np.ones(5, np.float32)}, '{}', "factor 'blur_day' lacks blur_day.coef or blur_day.intercept_alpha"),
    ({**GOOD, "blur_day.coef": np.ones((5, 2), np.float32)}, '{}', "coef of shape (5, 2) and intercept_alpha of shape (2,)"),
    ({**GOOD, "blur_day.coef": np.array([1, np.nan, 1, 1, 1], np.float32)}, '{}', "values that are not finite"),
    ({**GOOD, "fog.coef": np.ones(4, np.float32), "fog.intercept_alpha": np.zeros(2)}, '{}',
     "different widths [4, 5]"),
    (GOOD, "[" * 100_000, "metadata train_rows is not valid JSON (nested deeper than 100"),
    (GOOD, '{"blur_day": "many"}', "train_rows must map factors to row counts"),
])
def test_a_tampered_probe_file_is_one_line(tmp_path, tensors, train_rows, says):
    from cleanmap_train.evaluation.linear_probe import ProbeFileError

    path = _probe_file(tmp_path, tensors, train_rows)
    with pytest.raises(ProbeFileError) as err:
        LinearProbe.load(path)
    assert str(err.value).startswith(f"{path}: ") and says in str(err.value) and "\n" not in str(err.value)


def test_a_probe_file_that_is_no_safetensors_is_one_line(tmp_path):
    from cleanmap_train.evaluation.linear_probe import ProbeFileError

    path = tmp_path / "linear_probe.safetensors"
    path.write_bytes(b"\xff" * 40)
    with pytest.raises(ProbeFileError, match=r"linear_probe.safetensors: not a readable linear probe"):
        LinearProbe.load(path)


def test_factor_learning_refuses_a_tampered_probe_before_scoring(tmp_path, monkeypatch):
    """eval/factor_learning.py --probe checks the file before the scoring pass (which is never reached)."""
    import importlib.util
    import sys
    from pathlib import Path

    import cleanmap_train.scoring as scoring

    script = Path(__file__).resolve().parents[2] / "eval" / "factor_learning.py"
    spec = importlib.util.spec_from_file_location("factor_learning", script)
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "factor_learning", mod)
    spec.loader.exec_module(mod)

    def no_scoring(*a, **k):
        raise AssertionError("scored before the probe was checked")

    monkeypatch.setattr(scoring, "score_dataset", no_scoring)
    probe = _probe_file(tmp_path, {"blur_day.coef": np.ones(5, np.float32)})
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / "config.json").write_text("{}")  # never opened: the probe fails first
    with pytest.raises(SystemExit, match=r"--probe .*linear_probe.safetensors: factor 'blur_day' lacks"):
        mod.main(["--model", str(tmp_path / "model"), "--probe", str(probe), "--out", str(tmp_path / "out")])
