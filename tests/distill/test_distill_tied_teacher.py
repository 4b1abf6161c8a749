"""A teacher whose LLM ties its LM head to its embeddings (SmolLM2-like) distils like any other: its
cache fills, the student trains, exports to ONNX and scores."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from distill_helpers import TEACHER_OVERRIDES, train_cli
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.distill import StudentScorer
from cleanmap_train.distill.onnx_scorer import OnnxStudentScorer
from cleanmap_train.model import CleanMapModel, load_architecture
from cleanmap_train.scoring import ScoringConfig

pytestmark = pytest.mark.slow


def test_onnx_student_of_a_tied_teacher(tmp_path, synth_dir):
    torch.manual_seed(0)
    arch = load_architecture("tiny_conv", {**TEACHER_OVERRIDES, "llm.config.tie_word_embeddings": True})
    teacher = CleanMapModel.from_config(arch, init="random")
    base = teacher.base_llm
    assert base.get_output_embeddings().weight is base.get_input_embeddings().weight
    teacher.save_pretrained(tmp_path / "teacher")
    ScoringConfig(factors_set="clear_day", batch_size=20).save(tmp_path / "teacher")
    assert train_cli(tmp_path / "run", tmp_path / "teacher", synth_dir) == 0
    summary = json.loads((tmp_path / "run" / "train_summary.json").read_text())
    assert summary["global_step"] == 6
    out = tmp_path / "onnx"
    assert main(["export", "--checkpoint", str(tmp_path / "run" / "final"), "--out", str(out), "--format", "onnx"]) == 0
    assert json.loads((out / "export_info.json").read_text())["parity"]["max_abs_delta_p"] <= 1e-4
    rng = np.random.default_rng(0)
    images = [Image.fromarray(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)) for _ in range(3)]
    ort, pt = OnnxStudentScorer(out), StudentScorer.from_pretrained(tmp_path / "run" / "final", device="cpu")
    a, ca = ort.distributions(ort.pixel_values(images))
    b, cb = pt.distributions(pt.pixel_values(images))
    assert a.keys() == b.keys() and max(float(np.abs(a[k] - b[k]).max()) for k in b) <= 1e-4
    assert np.abs(ca - cb).max() <= 1e-4
