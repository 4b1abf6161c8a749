"""eval/bench_deploy.py: the agreement figures and one form's measurement, in this process."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
from distill_helpers import REPO

from cleanmap_train.cli import main
from cleanmap_train.config import to_dict
from cleanmap_train.scoring import ScoringConfig

pytestmark = pytest.mark.slow

spec = importlib.util.spec_from_file_location("bench_deploy", REPO / "eval" / "bench_deploy.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def _row(dpcs, p_vis, score):
    return {"dpcs": dpcs, "factors": {"visibility": score}, "distributions": {"visibility": p_vis}}


def test_agreement_figures():
    a = [0.0] * 11
    b = [0.0] * 11
    a[3], b[3], b[4] = 1.0, 0.75, 0.25
    teacher = [_row(1.0, a, 3), _row(2.0, a, 3), _row(3.0, a, 3)]
    other = [_row(1.5, a, 3), _row(2.5, b, 4), _row(2.0, a, 3)]
    out = bench.agreement(teacher, other, ("visibility",))
    assert out["dpcs_srcc"] == pytest.approx(0.5) and out["dpcs_mae"] == pytest.approx((0.5 + 0.5 + 1.0) / 3)
    assert out["factor_exact"] == pytest.approx(2 / 3) and out["max_abs_delta_p"] == pytest.approx(0.25)
    assert bench.agreement(teacher, teacher, ("visibility",))["max_abs_delta_p"] == 0.0


def test_measure_the_onnx_student(distill_run, synth_dir, tmp_path):
    out = tmp_path / "onnx"
    assert main(["export", "--checkpoint", str(distill_run / "final"), "--out", str(out), "--format", "onnx"]) == 0
    scoring = to_dict(ScoringConfig.for_directory(distill_run / "final"))
    m = bench.measure(str(out), scoring, str(synth_dir), 5, 1, 1)
    assert m["n_images"] == 5 and len(m["rows"]) == 5 and m["ms_per_image_batch1"] > 0
    assert m["images_per_second_batch32"] > 0 and m["peak_rss_mib"] >= m["rss_before_model_mib"] > 0
    assert isinstance(m["rss_added_mib"], float)
    import onnx

    graph = onnx.load(str(out / "model.onnx")).graph
    assert m["params"] == sum(int(np.prod(t.dims)) for t in graph.initializer) > 10_000
    assert m["bytes_on_disk"] == (out / "model.onnx").stat().st_size


def test_quantized_forms_compared_in_one_process(distill_run, synth_dir, tmp_path):
    import datasets
    import onnx

    forms = bench.quantized_forms(distill_run / "final", tmp_path)
    ops = {name: {n.op_type for n in onnx.load(str(d / json.loads((d / "config.json").read_text())["onnx"]["file"]))
                  .graph.node} for name, d in forms.items()}
    assert "QuantizeLinear" not in ops["float32"] and "DynamicQuantizeLinear" in ops["int8 dynamic"]
    assert "QuantizeLinear" in ops["int8 static"] and "DynamicQuantizeLinear" not in ops["int8 static"]
    ds = datasets.load_from_disk(str(synth_dir))
    images = [ds[i]["image"].convert("RGB") for i in range(6)]
    out = bench.compare_quantized(forms, images, repeats=2, threads=1)
    assert len(out["rounds"]) == 2 and all(r["load_average_1min"] >= 0 for r in out["rounds"])
    ref = out["forms"]["float32"]
    a = ref["agreement_vs_float32"]  # float32 against itself (its DPCS may be one value on 6 images: no SRCC)
    assert a["max_abs_delta_p"] == 0.0 and a["dpcs_mae"] == 0.0 and a["factor_exact"] == 1.0
    assert out["forms"]["int8 static"]["bytes_on_disk"] < ref["bytes_on_disk"]
    assert 0.0 < out["forms"]["int8 static"]["agreement_vs_float32"]["max_abs_delta_p"] < 0.2
    assert "| int8 static |" in bench.quantized_table(out)
