"""The student on the teacher's tower: the same tower bit for bit, the teacher run from its tokens,
the feature cache shared, a trained head that agrees, an int8 file that keeps the head in float."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from distill_helpers import RECIPE, TEACHER_OVERRIDES, read_metrics

from cleanmap_train.cli import main
from cleanmap_train.config import ConfigError
from cleanmap_train.distill import CleanMapStudent
from cleanmap_train.distill.student import load_student_architecture
from cleanmap_train.distill.teacher_tower import student_on_teacher_tower, teacher_tower_mismatches
from cleanmap_train.model import CleanMapModel
from cleanmap_train.model.vision import tower_tokens
from cleanmap_train.scoring import load_scorer

#: The head's width and the run: 120 steps of 10 images over the cached tokens (seconds).
TOWER_RUN = ["model.architecture=student_teacher_tower", "model.overrides.head.hidden=64", "model.overrides.head.norm=true", "data.feature_cache=true",
             "run.batch_size=10", "run.save_steps=null", "run.eval_steps=40", "run.logging_steps=20",
             "run.progress_bar=false", "run.cpu_threads=1", "optim.lr=1.0e-2", "data.eval_fraction=0.25",
             "distill.kd_ratio=1.0"]


def _student(teacher_dir, *overrides):
    from cleanmap_train.scoring import ScoringConfig

    keys = ScoringConfig.for_directory(teacher_dir).factor_keys
    cfg = load_student_architecture("student_teacher_tower", ["head.hidden=32", *overrides])
    import dataclasses

    return student_on_teacher_tower(dataclasses.replace(cfg, factors=keys), teacher_dir)


@pytest.fixture(scope="module")
def varied_teacher(tmp_path_factory) -> Path:
    """The tiny random teacher with its value, output, projector and LM-head weights scaled up, so its
    answers vary from image to image (a random LLM's barely do: E[S] std 0.001 over 40 images)."""
    from cleanmap_train.model import load_architecture
    from cleanmap_train.scoring import ScoringConfig

    torch.manual_seed(0)
    model = CleanMapModel.from_config(load_architecture("tiny_conv", TEACHER_OVERRIDES), init="random")
    with torch.no_grad():
        for name, p in model.named_parameters():
            if any(k in name for k in ("v_proj", "o_proj", "lm_head", "projector")):
                p.mul_(10.0)
    d = tmp_path_factory.mktemp("varied") / "teacher"
    model.save_pretrained(d)
    ScoringConfig(factors_set="clear_day", batch_size=20).save(d)
    return d


@pytest.fixture(scope="module")
def tower_run(tmp_path_factory, varied_teacher, synth_dir):
    """A ``tower: teacher`` distillation through ``cleanmap train`` (120 steps); returns OUTPUT_DIR."""
    out = tmp_path_factory.mktemp("tower") / "run"
    assert main(["train", "--config", str(RECIPE), "--data", str(synth_dir), "--output-dir", str(out),
                 "--max-steps", "120", f"distill.teacher={varied_teacher}", *TOWER_RUN]) == 0
    return out


def test_the_students_tower_is_the_teachers_bit_for_bit(teacher_dir):
    student = _student(teacher_dir)
    teacher = CleanMapModel.from_pretrained(teacher_dir)
    assert teacher_tower_mismatches(student.vision_tower, teacher.vision_tower) == []
    assert student.config.vision == teacher.config.vision and student.init == "teacher"
    src = student.tower_source
    assert src["tower_fingerprint"] == src["teacher_tower_fingerprint"] and src["teacher"] == str(teacher_dir)
    x = torch.rand(3, 3, 64, 64) * 2 - 1
    with torch.no_grad():
        assert torch.equal(student.features(x), tower_tokens(teacher.vision_tower, x, teacher.config.vision))
    assert not any(p.requires_grad for p in student.vision_tower.parameters())
    assert all(p.requires_grad for p in student.head.parameters())
    # one flipped bit in one tensor is named
    other = _student(teacher_dir)
    w = next(iter(other.vision_tower.state_dict().values()))
    w.view(torch.int32).view(-1)[0] ^= 1
    assert teacher_tower_mismatches(other.vision_tower, teacher.vision_tower) == \
        [next(iter(other.vision_tower.state_dict()))]


def test_a_tower_student_needs_an_mllm_teacher(tower_run, tmp_path):
    with pytest.raises(ConfigError, match="shares an MLLM teacher's frozen tower"):
        _student(tower_run / "final")  # a student directory is no MLLM
    with pytest.raises(ValueError, match="build it with"):
        CleanMapStudent.from_config(load_student_architecture("student_teacher_tower"))


def test_the_teacher_from_its_tokens_gives_its_rows(teacher_dir, synth_dir):
    import datasets

    scorer = load_scorer(teacher_dir, device="cpu")
    ims = [datasets.load_from_disk(str(synth_dir))[i]["image"] for i in range(6)]
    x = scorer.pixel_values(ims)
    tokens = tower_tokens(scorer.model.vision_tower, x, scorer.model.config.vision)
    direct, from_tokens = scorer.score_pixel_values(x), scorer.score_tokens(tokens)
    half = scorer.score_tokens(tokens.half().float())  # the feature cache's float16
    for a, b, c in zip(direct, from_tokens, half, strict=True):
        assert a == b  # float32 tokens: the same rows, bit for bit
        assert c["c_l"] == pytest.approx(a["c_l"], abs=1e-3)
        for k in a["distributions"]:
            assert np.abs(np.array(c["distributions"][k]) - a["distributions"][k]).max() < 1e-3


@pytest.mark.slow
def test_a_tower_student_agrees_with_its_tiny_teacher(tower_run, varied_teacher, synth_dir):
    info = json.loads((tower_run / "teacher_cache.json").read_text())
    assert info["train"]["teacher_inputs"] == "tower tokens" and info["train"]["computed"] == 30
    assert info["feature_cache"]["train"]["entries_computed_here"] == 30
    evals = [m for m in read_metrics(tower_run) if "eval_kl" in m]
    assert [m["step"] for m in evals] == [40, 80, 120]
    kl = [m["eval_kl"] for m in evals]
    assert kl[-1] < kl[0] and kl[-1] < 0.005, kl
    # the images as a deployed student scores them (its own transform and tower): closer to the
    # teacher's image-by-image answers than the best constant answer (the teacher's mean over all 40)
    import datasets

    images = [row["image"] for row in datasets.load_from_disk(str(synth_dir))]
    teacher = load_scorer(varied_teacher, device="cpu")
    student = load_scorer(tower_run / "final", config=teacher.config, device="cpu")
    t_rows, s_rows = teacher.score_images(images), student.score_images(images)
    keys = teacher.config.factor_keys
    p = np.array([[r["distributions"][k] for k in keys] for r in t_rows])
    q = np.array([[r["distributions"][k] for k in keys] for r in s_rows])

    def kl_to(ref):
        return float((p * (np.log(np.clip(p, 1e-12, 1)) - np.log(np.clip(ref, 1e-12, 1)))).sum(-1).mean())

    assert kl_to(q) < 0.9 * kl_to(p.mean(0, keepdims=True)), (kl_to(q), kl_to(p.mean(0, keepdims=True)))
    assert np.mean([a["visibility"] == b["visibility"] for a, b in zip(t_rows, s_rows, strict=True)]) >= 0.9
    saved = json.loads((tower_run / "final" / "config.json").read_text())
    assert saved["tower"] == "teacher" and saved["head"]["input"] == "tokens"
    assert saved["weights"]["tower_source"]["tower_fingerprint"] == info["feature_cache"]["train"]["fingerprint"]
    back = CleanMapStudent.from_pretrained(tower_run / "final")
    assert back.tower_source == saved["weights"]["tower_source"]


@pytest.mark.slow
def test_a_second_run_reads_every_token_and_teacher_row_from_the_caches(tower_run, varied_teacher, synth_dir, tmp_path):
    out = tmp_path / "again"
    assert main(["train", "--config", str(RECIPE), "--data", str(synth_dir), "--output-dir", str(out),
                 "--max-steps", "2", f"distill.teacher={varied_teacher}",
                 f"distill.cache_dir={tower_run / 'teacher_cache'}", *TOWER_RUN]) == 0
    info = json.loads((out / "teacher_cache.json").read_text())
    assert (info["train"]["computed"], info["eval"]["computed"]) == (0, 0) and not info["train"]["teacher_loaded"]
    assert info["feature_cache"]["train"]["entries_computed_here"] == 0
    assert info["feature_cache"]["train"]["entries_found"] == 30


@pytest.mark.slow
def test_int8_quantises_the_tower_and_keeps_the_head_in_float(tower_run, tmp_path):
    out = tmp_path / "int8"
    assert main(["export", "--checkpoint", str(tower_run / "final"), "--out", str(out), "--format", "onnx",
                 "--quantize", "int8"]) == 0
    info = json.loads((out / "export_info.json").read_text())
    assert info["parity"]["passed"] and info["parity"]["max_abs_delta_p"] <= 1e-4  # float32 file vs PyTorch
    graph = onnx.load(str(out / "model.int8.onnx")).graph
    dequantized = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    heads = [n for n in graph.node if n.op_type in ("Gemm", "MatMul")]
    # every convolution but the first two (which read the image) reads int8 weights
    assert len(convs) > 2 and not any(set(n.input) & dequantized for n in convs[:2])
    assert all(set(n.input) & dequantized for n in convs[2:])
    assert heads and not any(set(n.input) & dequantized for n in heads)  # the head stays in float32
