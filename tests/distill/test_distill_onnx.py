"""The student in ONNX: parity with PyTorch on real photos, the same rows through ``cleanmap score``,
the int8 variant's parity reported, and the model card in both export forms."""

from __future__ import annotations

import json

import datasets
import numpy as np
import onnx
import pytest
from huggingface_hub import ModelCard

from cleanmap_train.cli import main
from cleanmap_train.distill import StudentScorer
from cleanmap_train.distill.onnx_export import REAL_IMAGES, image_deltas, real_photos
from cleanmap_train.distill.onnx_scorer import NumpyImageTransform, OnnxStudentScorer
from cleanmap_train.distill.student import CleanMapStudent, load_student_architecture
from cleanmap_train.scoring import load_scorer
from cleanmap_train.scoring.model_card import card_figures, last_eval_metrics

pytestmark = pytest.mark.slow

TINY = {"vision.image_size": 64, "vision.timm_kwargs.channels": [8, 16, 32, 64], "vision.timm_kwargs.stem_width": 8}


@pytest.fixture(scope="module")
def onnx_export(distill_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "student_onnx"
    assert main(["export", "--checkpoint", str(distill_run / "final"), "--out", str(out), "--format", "onnx"]) == 0
    return out


@pytest.mark.parametrize("crop_mode", ["squash", "center"])
def test_numpy_transform_matches_the_timm_transform(crop_mode):
    student = CleanMapStudent.from_config(load_student_architecture(
        "student_resnet10t_half", {**TINY, "vision.crop_mode": crop_mode}))
    cfg = {k: list(v) if isinstance(v, tuple) else v for k, v in student.image_transform.data_config.items()}
    transform = NumpyImageTransform(cfg)
    photos = real_photos()
    assert len(photos) == 13 and len({im.size for _, im in photos}) == 5  # 2 per source (1 in culane_sample), five image sizes
    for _, im in photos:
        np.testing.assert_allclose(transform(im), student.image_transform(im).numpy(), atol=2e-6, rtol=0)


def test_onnx_export_parity_opset_and_dynamic_batch(onnx_export, distill_run):
    info = json.loads((onnx_export / "export_info.json").read_text())
    assert info["format"] == "onnx" and info["onnx"]["opset"] == 17 and info["weights"] == ["model.onnx"]
    par = info["parity"]
    assert par["passed"] and par["max_abs_delta_p"] <= 1e-4 and par["max_abs_delta_c_l"] <= 1e-4
    assert "13 real photos" in par["probe"] and str(REAL_IMAGES) in par["probe"]
    graph = onnx.load(str(onnx_export / "model.onnx")).graph
    assert graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    assert [d.dim_value for d in graph.input[0].type.tensor_type.shape.dim[1:]] == [3, 64, 64]
    assert {o.name for o in graph.output} == {"score_logits", "clear_logit"}
    assert onnx.load(str(onnx_export / "model.onnx")).opset_import[0].version == 17
    # the parity figure, measured again here: ONNX Runtime vs PyTorch, batches of 1 and 7
    images = [im for _, im in real_photos()]
    ort_scorer, torch_scorer = OnnxStudentScorer(onnx_export), StudentScorer.from_pretrained(distill_run / "final",
                                                                                                device="cpu")
    for batch in (images[:1], images):
        a, ca = ort_scorer.distributions(ort_scorer.pixel_values(batch))
        b, cb = torch_scorer.distributions(torch_scorer.pixel_values(batch))
        assert max(float(np.abs(a[k] - b[k]).max()) for k in b) <= 1e-4 and np.abs(ca - cb).max() <= 1e-4
    card = ModelCard.load(onnx_export / "README.md")
    assert "opset 17, dynamic batch axis `batch`" in card.text
    assert f"max |delta p| = {par['max_abs_delta_p']:.3g}" in card.text


def test_score_cli_rows_through_onnxruntime_match_pytorch(onnx_export, distill_run, synth_dir, teacher_dir, tmp_path):
    exported = tmp_path / "torch_student"
    assert main(["export", "--checkpoint", str(distill_run / "final"), "--out", str(exported)]) == 0
    rows = {}
    for name, model in (("onnx", onnx_export), ("torch", exported)):
        out = tmp_path / f"{name}.jsonl"
        assert main(["score", "--model", str(model), "--images", str(synth_dir), "--out", str(out),
                     "--no-progress", "--device", "cpu"]) == 0
        rows[name] = [json.loads(line) for line in out.read_text().splitlines()]
    assert type(load_scorer(onnx_export)).__name__ == "OnnxStudentScorer"
    assert [r["id"] for r in rows["onnx"]] == [r["id"] for r in rows["torch"]] == list(datasets.load_from_disk(
        str(synth_dir))["id"])
    for a, b in zip(rows["onnx"], rows["torch"], strict=True):
        assert set(a) == set(b) and a["factors"].keys() == b["factors"].keys()
        assert a["dpcs"] == pytest.approx(b["dpcs"], abs=1e-3) and a["c_l"] == pytest.approx(b["c_l"], abs=1e-4)
        for k in a["distributions"]:
            np.testing.assert_allclose(a["distributions"][k], b["distributions"][k], atol=1e-4)
    # both forms carry the card, with the figures of the run they came from
    recorded = card_figures(last_eval_metrics(distill_run / "metrics.jsonl"))
    assert {"eval_loss", "eval_kl", "eval_mae"} <= set(recorded)
    for model in (onnx_export, exported):
        card = ModelCard.load(model / "README.md")
        assert {r.metric_config: r.metric_value for r in card.data.eval_results} == recorded
        assert "A distilled student imitates its teacher" in card.text
        assert card.data.base_model == [str(teacher_dir)] and card.data.datasets == [str(synth_dir)]


def test_int8_variant_reports_its_parity(distill_run, tmp_path, capsys):
    out = tmp_path / "int8"
    assert main(["export", "--checkpoint", str(distill_run / "final"), "--out", str(out), "--format", "onnx",
                 "--quantize", "int8", "--opset", "18"]) == 0
    printed = capsys.readouterr().out
    info = json.loads((out / "export_info.json").read_text())
    (variant,) = info["variants"]
    assert info["onnx"]["file"] == "model.int8.onnx" and info["onnx"]["opset"] == 18
    assert variant["bytes"] < variant["float32_bytes"] and "model.int8.onnx" in printed
    # the reported figure is the one measured: the int8 file against PyTorch on the same photos,
    # each scored alone (batch 1), so the figure does not depend on the batch's composition
    q = OnnxStudentScorer(out)
    ref = StudentScorer.from_pretrained(distill_run / "final", device="cpu")
    measured = [image_deltas(ref, q, im) for _, im in real_photos()]
    assert variant["parity"]["batch"] == 1
    assert variant["parity"]["max_abs_delta_p"] >= max(max(d.values()) for d, _ in measured) - 1e-12
    assert 0.0 < variant["parity"]["max_abs_delta_p"] < 0.2  # int8 moves the distributions, not wholesale
    # static QDQ: weights stored as int8 with their scales, activations quantised at calibrated ranges
    graph = onnx.load(str(out / "model.int8.onnx")).graph
    ops = {n.op_type for n in graph.node}
    assert {"QuantizeLinear", "DequantizeLinear", "Conv"} <= ops and "DynamicQuantizeLinear" not in ops
    assert any(t.data_type == onnx.TensorProto.INT8 for t in graph.initializer)
    dequantized = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    heads = [n for n in graph.node if n.op_type == "Gemm"]
    assert heads and not any(set(n.input) & dequantized for n in heads)  # the heads stay in float32
    assert variant["kind"] == "int8 static quantisation (QDQ)" and "static QDQ" in info["onnx"]["quantized"]
    assert not list(out.glob("*.prepared.onnx"))


def test_onnx_is_refused_for_the_mllm(teacher_dir, tmp_path):
    assert main(["export", "--checkpoint", str(teacher_dir), "--out", str(tmp_path / "x"), "--format", "onnx"]) == 2
    assert main(["export", "--checkpoint", str(teacher_dir), "--out", str(tmp_path / "y"), "--quantize", "int8"]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
