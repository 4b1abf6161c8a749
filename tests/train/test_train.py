"""Training loop: loss falls, trainable set, frozen tower untouched, resume is exact, outputs open."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from accelerate.utils import set_seed
from safetensors.torch import load_file

from cleanmap_train.model import CleanMapModel, load_architecture
from cleanmap_train.train import train
from cleanmap_train.train.checkpoint import list_checkpoints
from cleanmap_train.train.samples import training_sets
from cleanmap_train.train.trackers import read_metrics


@pytest.mark.slow
def test_loss_falls_trainable_set_and_frozen_tower(tmp_path, dataset_dir, tiny_recipe):
    recipe = tiny_recipe(tmp_path / "run", dataset_dir, max_steps=30, eval_steps=30)
    result = train(recipe)
    log = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert [r["step"] for r in log] == list(range(2, 31, 2))
    assert all({"step", "epoch", "loss", "lr"} <= set(r) for r in log)
    first, last = log[0]["loss"], sum(r["loss"] for r in log[-3:]) / 3
    # stated margin: LoRA + projector alone over a random LLM cut the loss by at least 30%
    assert last < 0.7 * first, (first, last)
    assert log[-1]["lr"] == pytest.approx(0.0, abs=1e-12)  # cosine reaches 0 at the last step
    assert max(r["lr"] for r in log) <= 3e-3
    assert {"eval_loss", "eval_mae", "eval_lane_clarity_acc"} <= set(log[-1])
    # visibility is the one factor task: the MAE over every labelled pair is its MAE
    assert log[-1]["eval_mae"] == pytest.approx(log[-1]["eval_mae/visibility"])
    # the reference error of answering the median held-out label, from the held-out labels alone
    _, held_out = training_sets(recipe.data, result_transform(recipe))
    labels = np.array([float(ex.answer) for ex in held_out.examples if ex.task == "visibility"])
    assert log[-1]["eval_mae_median/visibility"] == pytest.approx(np.abs(labels - np.median(labels)).mean())
    if np.ptp(labels) > 0 and "eval_srcc/visibility" in log[-1]:
        assert -1.0 <= log[-1]["eval_srcc/visibility"] <= 1.0
    # the final model opens directly; frozen tower bit-identical to a fresh seeded build
    final = CleanMapModel.from_pretrained(result.final_dir)
    fresh = _fresh_model(recipe)
    for k, v in fresh.vision_tower.state_dict().items():
        assert torch.equal(v, final.vision_tower.state_dict()[k]), k
    trained = CleanMapModel.from_pretrained(result.final_dir, trainable=True)
    names = trained.trainable_parameter_names()
    assert names and all(n.startswith("projector.") or ".lora_" in n for n in names)
    assert not torch.equal(fresh.projector.proj.weight, final.projector.proj.weight)
    summary = json.loads((tmp_path / "run" / "train_summary.json").read_text())
    assert summary["steps"] == 30 and summary["train_examples"] == 64  # 32 training rows x 2 tasks
    # every step a full batch of 8: 240 samples in 30 steps, both over the same training seconds
    assert summary["samples_per_second"] == pytest.approx(8 * summary["steps_per_second"], rel=1e-9)


def result_transform(recipe):
    """The image transform of the recipe's architecture (what the run's datasets used)."""
    return _fresh_model(recipe).image_transform


def _fresh_model(recipe):
    """The model as the run built it before training (same seed, same architecture)."""
    set_seed(recipe.run.seed)
    return CleanMapModel.from_config(load_architecture(recipe.model.architecture, recipe.model.overrides), "random")


@pytest.mark.slow
def test_tiny_recipe_setup_learns_fast(tmp_path, dataset_dir, tiny_recipe):
    """The tiny CPU recipe's trainable set: tower + embed_tokens/lm_head + LoRA + projector."""
    recipe = tiny_recipe(tmp_path / "run", dataset_dir, max_steps=20)
    recipe.model.overrides = {"vision": {"image_size": 64, "frozen": False},
                              "lora": {"modules_to_save": ["embed_tokens", "lm_head"]}}
    result = train(recipe)
    log = read_metrics(tmp_path / "run" / "metrics.jsonl")
    first, last = log[0]["loss"], sum(r["loss"] for r in log[-3:]) / 3
    assert last < 0.3 * first, (first, last)  # stated margin: the loss falls by at least 70%
    d = result.final_dir
    assert (d / "vision_tower.safetensors").is_file()
    fresh = _fresh_model(recipe)
    saved = load_file(str(d / "vision_tower.safetensors"))
    assert not torch.equal(saved["conv1.0.weight"], fresh.vision_tower.state_dict()["conv1.0.weight"])
    adapter = load_file(str(d / "adapter" / "adapter_model.safetensors"))
    assert any("lm_head" in k for k in adapter) and any("embed_tokens" in k for k in adapter)


@pytest.mark.slow
def test_resume_continues_the_same_run(tmp_path, dataset_dir, tiny_recipe):
    # 64 examples, batch 8, accumulation 2: 4 optimizer steps per epoch. Straight: 12 steps with a
    # checkpoint every 6, so checkpoint-6 sits in the middle of the second epoch.
    straight = tiny_recipe(tmp_path / "a", dataset_dir, max_steps=12, save_steps=6, save_total_limit=None,
                           gradient_accumulation_steps=2)
    ra = train(straight)
    ckpts = list_checkpoints(tmp_path / "a")
    assert [p.name for p in ckpts] == ["checkpoint-6", "checkpoint-12"]
    assert (ckpts[0] / "model" / "config.json").is_file() and not list(tmp_path.glob("a/.tmp-*"))
    state = json.loads((ckpts[0] / "trainer_state.json").read_text())
    assert (state["global_step"], state["epoch"], state["batches_in_epoch"], state["total_steps"]) == (6, 1, 4, 12)
    # the accelerate state holds only trained tensors, not the frozen base
    stored = load_file(str(ckpts[0] / "model.safetensors"))
    assert stored and all("lora_" in k or k.startswith("projector.") or "running_" in k or "num_batches" in k
                          for k in stored)
    # interrupted at 6: a new run directory that holds only checkpoint-6 (and the log), resumed to 12
    shutil.copytree(ckpts[0], tmp_path / "b" / "checkpoint-6")
    shutil.copy(tmp_path / "a" / "metrics.jsonl", tmp_path / "b" / "metrics.jsonl")
    resumed = tiny_recipe(tmp_path / "b", dataset_dir, max_steps=12, save_steps=6, save_total_limit=None,
                          gradient_accumulation_steps=2)
    rb = train(resumed, resume=True)
    assert rb.summary["resumed_from"].endswith("checkpoint-6") and rb.summary["steps"] == 6
    wa = load_file(str(ra.final_dir / "adapter" / "adapter_model.safetensors"))
    wb = load_file(str(rb.final_dir / "adapter" / "adapter_model.safetensors"))
    assert wa.keys() == wb.keys()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], atol=1e-6, rtol=0)
    pa = load_file(str(ra.final_dir / "adapter" / "projector.safetensors"))
    pb = load_file(str(rb.final_dir / "adapter" / "projector.safetensors"))
    for k in pa:
        torch.testing.assert_close(pa[k], pb[k], atol=1e-6, rtol=0)
    la, lb = read_metrics(tmp_path / "a" / "metrics.jsonl"), read_metrics(tmp_path / "b" / "metrics.jsonl")
    assert [r["step"] for r in lb] == [r["step"] for r in la]  # no duplicated or missing lines
    assert lb[-1]["loss"] == pytest.approx(la[-1]["loss"], abs=1e-6)
    assert lb[-1]["lr"] == pytest.approx(la[-1]["lr"], abs=1e-12)
    # resuming the finished run again changes nothing: same summary, final/ not rewritten
    summary_text = (tmp_path / "b" / "train_summary.json").read_text()
    final_mtime = (rb.final_dir / "config.json").stat().st_mtime_ns
    again = train(resumed, resume=True)
    assert (again.global_step, again.summary["steps"]) == (12, 6)
    assert again.last_log["loss"] == pytest.approx(lb[-1]["loss"], abs=1e-12)
    assert (tmp_path / "b" / "train_summary.json").read_text() == summary_text
    assert (rb.final_dir / "config.json").stat().st_mtime_ns == final_mtime
    # a changed schedule length is refused
    longer = tiny_recipe(tmp_path / "b", dataset_dir, max_steps=20, gradient_accumulation_steps=2)
    with pytest.raises(ValueError, match="LR schedule would change"):
        train(longer, resume=str(tmp_path / "b" / "checkpoint-6"))
