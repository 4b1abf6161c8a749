"""A student directory -> an ONNX export checked against PyTorch on real road photos.

``torch.onnx.export`` (TorchScript exporter, https://pytorch.org/docs/stable/onnx.html) writes the
tower and heads as ``model.onnx`` at a stated opset with a dynamic batch axis: input
``pixel_values`` (batch, 3, S, S) float32, outputs ``score_logits`` (batch, F, 11) and
``clear_logit`` (batch,). The directory's ``config.json`` (``model_type: cleanmap_student_onnx``)
holds the head order, the image preprocessing (the timm data config of the tower) and the ONNX
settings; :class:`~cleanmap_train.distill.onnx_scorer.OnnxStudentScorer` opens it.

Parity: the PyTorch student and the ONNX Runtime session each score the same images end to end
(their own image transforms; PyTorch in float32), one image at a time, and every answer probability and C_L must agree
within the tolerance (1e-4) or nothing is left at ``out``. The images are the real fixture photos
(``fixtures/real_images``, data_cards/real_fixtures.md) plus the synthetic probe batch.

With ``quantize="int8"`` a statically quantised copy is written beside it (``model.int8.onnx``):
onnxruntime's ``quant_pre_process`` (shape inference, graph optimisation), then
``quantize_static`` in the QDQ format: the convolutions with int8 weights per output channel and
uint8 activations whose ranges are calibrated (min/max) on real road photos (:func:`calibration_photos`: up to
:data:`CALIBRATION_PER_SOURCE` of each source folder, each through the scorer's own transform); the first
:data:`FLOAT_CONVS` convolutions, which read the image itself, stay in float32.
Its parity is measured the same way and reported, not gated; the directory then scores with the
int8 file. The heads (the pooled features' Gemm layers) stay in float32: quantising them too was
as fast and moved the DPCS ranking (SRCC 0.980 against float32 instead of 0.997 on 64 held-out
images). Dynamic quantisation (int8 weights, activation scales computed per batch at run
time) is not offered: on a convolutional student it ran 20x slower than float32 on a 2-core
Xeon (docs/deployment.md, "Deployment exports").
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from onnxruntime.quantization import CalibrationDataReader
from PIL import Image
from torch import nn

from ..atomic import write_json
from ..data.images import load_image
from ..scoring.settings import ScoringConfig
from .onnx_scorer import ONNX_MODEL_TYPE, OnnxStudentScorer
from .scorer import StudentScorer
from .student import CleanMapStudent

DEFAULT_OPSET = 17
ONNX_FILE = "model.onnx"
INT8_FILE = "model.int8.onnx"
REAL_IMAGES = Path(__file__).resolve().parents[2] / "fixtures" / "real_images"
PHOTOS_PER_SOURCE = 2
#: Calibration photos of the static int8 file taken from each source folder of the real photos.
CALIBRATION_PER_SOURCE = 40
#: The first convolutions (in graph order) kept in float32 by the int8 export: the stem and the
#: first block read the image itself, and their int8 form moved the shared-tower student's DPCS
#: most (SRCC against float32 on 400 held-out images: 0.800 all convolutions int8, 0.885 the first in
#: float32, 0.946 the first two; docs/deployment.md).
FLOAT_CONVS = 2


class _Heads(nn.Module):
    """The student's forward as plain tensors (what the ONNX graph computes)."""

    def __init__(self, student: CleanMapStudent):
        super().__init__()
        self.student = student

    def forward(self, pixel_values: torch.Tensor):
        out = self.student(pixel_values)
        return out.score_logits, out.clear_logit


def real_photos(root: Path = REAL_IMAGES, per_source: int = PHOTOS_PER_SOURCE) -> list[tuple[str, Image.Image]]:
    """The first ``per_source`` .jpg photos (sorted paths) of each source folder under ``root``
    (masks are .png and are skipped): several cameras and sizes. Raises naming ``root`` if none."""
    root = Path(root)
    picked = []
    for source in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        picked += sorted(p for p in source.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg"))[:per_source]
    if not picked:
        raise FileNotFoundError(f"{root}: no .jpg photos for the ONNX parity check")
    return [(str(p.relative_to(root)), load_image(p)) for p in picked]


def image_deltas(reference, candidate, image) -> tuple[dict[str, float], float]:
    """One image scored alone (batch 1) by both scorers -> (max |delta p| per factor, |delta C_L|).

    One image at a time, so the figure does not depend on which other images share the batch
    (dynamic quantisation computes its activation scales per batch)."""
    a_p, a_c = reference.distributions(reference.pixel_values([image]))
    b_p, b_c = candidate.distributions(candidate.pixel_values([image]))
    return {k: float(np.abs(a_p[k] - b_p[k]).max()) for k in a_p}, float(np.abs(a_c - b_c).max())


def _parity(reference, candidate, images) -> dict:
    deltas = [image_deltas(reference, candidate, im) for im in images]
    per_factor = {k: max(d[k] for d, _ in deltas) for k in deltas[0][0]}
    return {"max_abs_delta_p": max(per_factor.values()), "max_abs_delta_c_l": max(c for _, c in deltas),
            "per_factor": per_factor, "batch": 1}


def export_student_onnx(src: Path, tmp: Path, config: ScoringConfig, *, opset: int = DEFAULT_OPSET,
                        quantize: str | None = None, tolerance: float = 1e-4,
                        photos_root: Path = REAL_IMAGES, probe=()) -> dict:
    """Write the ONNX export of the student at ``src`` into ``tmp`` and check it.

    Returns the report fields ``onnx``, ``parity`` (gated by the caller) and ``variants``
    (the int8 copy, reported). ``probe``: extra PIL images scored in the parity check.
    """
    student = CleanMapStudent.from_pretrained(src).float().eval()
    size = student.config.vision.image_size
    tmp.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(2, 3, size, size)
    torch.onnx.export(_Heads(student), (dummy,), str(tmp / ONNX_FILE), dynamo=False, opset_version=opset,
                      input_names=["pixel_values"], output_names=["score_logits", "clear_logit"],
                      dynamic_axes={"pixel_values": {0: "batch"}, "score_logits": {0: "batch"},
                                    "clear_logit": {0: "batch"}})
    import onnx

    onnx.checker.check_model(str(tmp / ONNX_FILE))
    data_cfg = {k: v for k, v in student.image_transform.data_config.items()
                if k in ("input_size", "interpolation", "mean", "std", "crop_mode", "crop_pct")}
    data_cfg = {k: list(v) if isinstance(v, tuple) else v for k, v in data_cfg.items()}
    onnx_info = {"file": ONNX_FILE, "opset": opset, "input": "pixel_values", "input_shape": ["batch", 3, size, size],
                 "outputs": {"score_logits": ["batch", len(student.factor_keys), 11], "clear_logit": ["batch"]},
                 "batch_axis": "batch", "exporter": f"torch.onnx.export (TorchScript) torch {torch.__version__}",
                 "quantized": None}
    source_cfg = json.loads((src / "config.json").read_text())
    meta = {"model_type": ONNX_MODEL_TYPE, "name": source_cfg.get("name"), "factor_keys": list(student.factor_keys),
            "preprocess": data_cfg, "onnx": onnx_info, "student": source_cfg}
    write_json(tmp / "config.json", meta)
    config.save(tmp)
    photos = real_photos(photos_root)
    images = [im for _, im in photos] + list(probe)
    parity_cfg = dataclasses.replace(config, weights={}, dtype="float32")
    reference = StudentScorer(student, parity_cfg, device="cpu")
    par = _parity(reference, OnnxStudentScorer(tmp, parity_cfg), images)
    probe_text = f"{len(photos)} real photos ({photos_root}: {', '.join(n for n, _ in photos)})"
    if probe:
        probe_text += f" + {len(probe)} synthetic probe images"
    par.update(probe=probe_text, dtype="float32", tolerance=tolerance,
               passed=max(par["max_abs_delta_p"], par["max_abs_delta_c_l"]) <= tolerance)
    report = {"format": "onnx", "onnx": onnx_info, "parity": par, "variants": []}
    if quantize is None or not par["passed"]:
        return report
    if quantize != "int8":
        raise ValueError(f"quantize must be None or 'int8', got {quantize!r}")
    quantize_static_int8(tmp / ONNX_FILE, tmp / INT8_FILE, OnnxStudentScorer(tmp, parity_cfg).transform,
                         calibration_photos(photos_root))
    meta["onnx"] = {**onnx_info, "file": INT8_FILE, "float32_file": ONNX_FILE,
                    "quantized": "int8 static QDQ of the convolutions (onnxruntime quantize_static: per-channel "
                                 f"QInt8 weights, QUInt8 activations, min/max calibrated on real photos of "
                                 f"{photos_root}); the first {FLOAT_CONVS} convolutions and the heads in float32"}
    write_json(tmp / "config.json", meta)
    q = _parity(reference, OnnxStudentScorer(tmp, parity_cfg), images)
    report["onnx"] = meta["onnx"]
    report["variants"].append({"file": INT8_FILE, "kind": "int8 static quantisation (QDQ)", "parity": q,
                               "bytes": (tmp / INT8_FILE).stat().st_size, "float32_bytes": (tmp / ONNX_FILE).stat().st_size})
    return report



def calibration_photos(root: Path = REAL_IMAGES, per_source: int = CALIBRATION_PER_SOURCE) -> list[Image.Image]:
    """Up to ``per_source`` .jpg photos (sorted paths) of each source folder under ``root``."""
    return [im for _, im in real_photos(root, per_source)]


class PhotoCalibration(CalibrationDataReader):
    """onnxruntime's calibration reader over road photos: one photo at a time as
    ``{"pixel_values": (1, 3, S, S) float32}``, through the ONNX scorer's own image transform."""

    def __init__(self, transform, photos: list[Image.Image]):
        self._batches = iter([{"pixel_values": transform(im)[None]} for im in photos])

    def get_next(self) -> dict | None:
        return next(self._batches, None)


def quantize_static_int8(fp32_file: Path, out_file: Path, transform, photos: list[Image.Image]) -> None:
    """``fp32_file`` -> ``out_file``: the convolutions in static QDQ int8 (per-channel weights, uint8
    activations calibrated by min/max over ``photos``) but the first :data:`FLOAT_CONVS`, the heads in
    float32."""
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if not photos:
        raise ValueError(f"{fp32_file}: no calibration photos for static int8 quantisation")
    import onnx

    prepared = out_file.with_name(out_file.stem + ".prepared.onnx")
    try:
        quant_pre_process(str(fp32_file), str(prepared))
        convs = [n.name for n in onnx.load(str(prepared)).graph.node if n.op_type == "Conv"]
        quantize_static(str(prepared), str(out_file), PhotoCalibration(transform, photos), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, op_types_to_quantize=["Conv"],
                        nodes_to_exclude=convs[:FLOAT_CONVS])
    finally:
        prepared.unlink(missing_ok=True)
