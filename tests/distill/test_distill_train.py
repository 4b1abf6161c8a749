"""``cleanmap train`` with ``kind: distill``: the recipe, the loss falling, resume reusing the cache."""

from __future__ import annotations

import json
import shutil

import datasets
import numpy as np
import pytest
import torch
from distill_helpers import RECIPE, read_metrics, train_cli

from cleanmap_train.config import ConfigError
from cleanmap_train.distill import CleanMapStudent, TeacherCache, distillation_loss, kd_kl
from cleanmap_train.distill.data import DistillDataset
from cleanmap_train.train import load_recipe


def test_recipe_loads_strictly():
    r = load_recipe(RECIPE)
    assert r.kind == "distill" and r.distill.kd_ratio == 1.0 and r.distill.temperature == 2.0
    assert r.model.architecture == "student_teacher_tower" and r.data.feature_cache and r.distill.extra_data == []
    assert r.distill.clarity_logit_weight > 0
    with pytest.raises(ConfigError, match="clarity_logit_weight must be >= 0"):
        load_recipe(RECIPE, ["distill.clarity_logit_weight=-1"])
    with pytest.raises(ConfigError, match="distill.kd_ratoi: unknown key"):
        load_recipe(RECIPE, ["distill.kd_ratoi=0.5"])
    with pytest.raises(ConfigError, match="kd_ratio must be in"):
        load_recipe(RECIPE, ["distill.kd_ratio=1.5"])
    with pytest.raises(ConfigError, match="applies only to a kind: distill recipe"):
        load_recipe(RECIPE, ["kind=mllm"])
    with pytest.raises(ConfigError, match="needs distill.teacher"):
        load_recipe(RECIPE, ["distill.teacher=null"])


@pytest.mark.slow
def test_student_moves_toward_the_teacher(distill_run):
    evals = [m for m in read_metrics(distill_run) if "eval_kl" in m]
    assert [m["step"] for m in evals] == [1, 2, 3, 4, 5, 6]
    kl = [m["eval_kl"] for m in evals]
    # held-out KL(teacher || student) falls at every step, to well below where it started
    assert all(b < a for a, b in zip(kl, kl[1:], strict=False)) and kl[-1] < 0.7 * kl[0], kl
    assert all(np.isfinite(kl)) and all(m["eval_mae"] > 0 for m in evals)
    info = json.loads((distill_run / "teacher_cache.json").read_text())
    # 30 train + 10 held-out images, each run through the teacher once (6 steps = 2 epochs)
    assert (info["train"]["computed"], info["eval"]["computed"]) == (30, 10)
    summary = json.loads((distill_run / "train_summary.json").read_text())
    assert summary["steps"] == 6 and (summary["train_examples"], summary["eval_examples"]) == (30, 10)
    # 3 full batches of 10 per epoch: 60 samples in 6 steps, over the same training seconds
    assert summary["samples_per_second"] == pytest.approx(10 * summary["steps_per_second"], rel=1e-9)


@pytest.mark.slow
def test_resume_reuses_the_teacher_cache(distill_run, teacher_dir, synth_dir, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(distill_run, out)
    parts = {p: p.stat().st_mtime_ns for p in (out / "teacher_cache").rglob("part-*.safetensors")}
    assert len(parts) == 2
    before = CleanMapStudent.from_pretrained(out / "final").state_dict()
    assert train_cli(out, teacher_dir, synth_dir, "--resume", str(out / "checkpoint-3")) == 0
    info = json.loads((out / "teacher_cache.json").read_text())
    assert info["train"] == {**info["train"], "reused": 30, "computed": 0, "teacher_loaded": False}
    assert info["eval"] == {**info["eval"], "reused": 10, "computed": 0, "teacher_loaded": False}
    assert {p: p.stat().st_mtime_ns for p in parts} == parts
    after = CleanMapStudent.from_pretrained(out / "final").state_dict()
    for k, v in before.items():
        assert torch.allclose(v.double(), after[k].double(), atol=1e-5), k
    assert [m["step"] for m in read_metrics(out) if "eval_kl" in m] == [1, 2, 3, 4, 5, 6]


@pytest.mark.slow
def test_kl_of_the_student_against_itself_is_zero(distill_run, synth_dir, tmp_path):
    """The trained student, exported as a teacher, distils into itself with zero KL."""
    student = CleanMapStudent.from_pretrained(distill_run / "final")
    rows = datasets.load_from_disk(str(synth_dir)).select(range(8))
    targets, stats = TeacherCache(distill_run / "final", tmp_path).targets(rows)
    assert stats.computed == 8 and targets.factor_keys == student.factor_keys
    ds = DistillDataset(rows, targets, student.factor_keys, student.image_transform, ("lane_clarity",), "synth")
    batch = {k: torch.stack([ds[i][k] for i in range(len(ds))]) for k in ds[0]}
    with torch.no_grad():
        out = student(batch["pixel_values"])
    kl = kd_kl(batch["teacher_probs"].double(), out.score_logits.double())
    assert float(kl.abs().max()) < 1e-6
    loss = distillation_loss(out.score_logits, out.clear_logit, batch["teacher_probs"], batch["teacher_c_l"],
                             kd_ratio=1.0, temperature=2.0)
    assert float(loss.kd) < 1e-5 and float(loss.loss) < 1e-5
