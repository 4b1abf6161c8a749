"""The tower-pretraining stage: it learns the labels, touches only tower + projector, and a
second start of the same run loads it instead of training again (exact resume)."""

from __future__ import annotations

import json

import datasets
import pytest
import torch
from safetensors.torch import load_file

from cleanmap_train.config import ConfigError
from cleanmap_train.model import CleanMapModel
from cleanmap_train.train import load_recipe, train
from cleanmap_train.train.pretrain import (
    PretrainSection,
    answer_targets,
    factor_tasks,
    mirrored_columns,
    pretrain_lane_tasks,
    pretrain_tower,
)
from cleanmap_train.train.samples import graded_clarity_answer


def _stage_recipe(tiny_recipe, out, dataset_dir, steps=12, **run):
    recipe = tiny_recipe(out, dataset_dir, **run)
    recipe.data.tasks = ["blur_day", "visibility", "lane_clarity"]
    recipe.pretrain = PretrainSection(steps=steps, batch_size=8, lr=3e-3, logging_steps=3)
    return recipe


def test_answer_targets_use_the_prompt_scale_and_skip_nulls():
    ds = datasets.Dataset.from_dict({"degradation": [2, None, 10], "visibility": [7, 3, None]})
    t = answer_targets(ds, ("degradation", "visibility"), "toy")
    # the wear prompt asks for the lane condition: answer = 10 - severity
    assert t.tolist() == [[8, 7], [-100, 3], [0, -100]]
    with pytest.raises(ValueError, match="toy row 1: visibility label 11"):
        answer_targets(datasets.Dataset.from_dict({"visibility": [3, 11]}), ("visibility",), "toy")
    assert factor_tasks(("description", "blur_day", "lane_clarity", "visibility")) == ("blur_day", "visibility")


def test_lane_questions_get_read_outs_and_a_mirror_swaps_their_sides():
    import json as _json

    lanes = {"v": 1, "complete": True, "ego_lane": 2, "lines": [
        {"side": -2, "style": "solid", "colour": "yellow", "visible": True},
        {"side": -1, "style": "dashed", "colour": "white", "visible": True},
        {"side": 1, "style": "solid", "colour": "white", "visible": False}]}
    ds = datasets.Dataset.from_dict({"visibility": [7, 5], "lanes": [_json.dumps(lanes), None]})
    tasks = ("visibility", *pretrain_lane_tasks(("lane_questions_are_expanded_by_the_recipe", "lane_count", "ego_lane",
                                                 "left_line_type", "right_line_visible", "left_line_position")))
    assert tasks == ("visibility", "lane_count", "ego_lane", "left_line_type", "right_line_visible")  # no 0..100 grid
    t = answer_targets(ds, tasks, "toy")
    # answer indices: 2 visible lines ("0".."8": 2); lane 2 from the left ("1".."8": 1); the left line
    # "dashed" (solid, dashed, double: 1); the right line visible "no" (yes, no: 1); no lanes, no targets
    assert t.tolist() == [[7, 2, 1, 1, 1], [5, -100, -100, -100, -100]]
    swap, unknown = mirrored_columns(("visibility", "left_line_type", "right_line_type", "ego_lane", "left_line_colour"))
    assert swap == [0, 2, 1, 3, 4] and unknown == [3, 4]  # no right colour to take: unknown, as the ego lane


def test_graded_lane_clarity_draws_follow_visibility():
    import numpy as np

    rng = np.random.default_rng(0)
    for vis, want in ((0, 0.0), (3, 0.3), (10, 1.0)):
        share = np.mean([graded_clarity_answer(vis, rng) == "clear" for _ in range(4000)])
        assert share == pytest.approx(want, abs=0.03), vis


@pytest.mark.slow
def test_stage_learns_and_leaves_the_llm_and_the_global_rng_alone(dataset_dir):
    from cleanmap_train.model import load_architecture

    torch.manual_seed(0)
    model = CleanMapModel.from_config(load_architecture("tiny_conv", {"vision": {"image_size": 64, "frozen": True}}))
    ds = datasets.load_from_disk(str(dataset_dir))
    llm_before = {k: v.clone() for k, v in model.llm.state_dict().items()}
    tower_before = {k: v.clone() for k, v in model.vision_tower.state_dict().items()}
    rng_before = torch.random.get_rng_state()
    summary = pretrain_tower(model, ds, ("blur_day", "visibility", "lane_clarity"),
                             PretrainSection(steps=40, batch_size=8, lr=3e-3, logging_steps=5), seed=1)
    assert torch.equal(torch.random.get_rng_state(), rng_before)  # own generator: LoRA dropout stream untouched
    assert summary["tasks"] == ["blur_day", "visibility"] and summary["images"] == len(ds)
    losses = [e["loss"] for e in summary["losses"]]
    assert len(losses) == 8 and losses[-1] < 0.8 * losses[0], losses  # stated margin: -20% in 40 steps
    for k, v in model.llm.state_dict().items():
        assert torch.equal(v, llm_before[k]), k
    changed = [k for k, v in model.vision_tower.state_dict().items() if not torch.equal(v, tower_before[k])]
    assert "conv1.0.weight" in changed
    assert not any(p.requires_grad for p in model.vision_tower.parameters())  # frozen again
    assert not model.vision_tower.training


@pytest.mark.slow
def test_run_writes_the_stage_and_a_restart_loads_it(tmp_path, dataset_dir, tiny_recipe):
    recipe = _stage_recipe(tiny_recipe, tmp_path / "a", dataset_dir, max_steps=6, save_steps=3)
    result = train(recipe)
    stage = tmp_path / "a" / "pretrain"
    summary = json.loads((stage / "summary.json").read_text())
    assert summary["steps"] == 12 and [e["step"] for e in summary["losses"]] == [3, 6, 9, 12]
    assert result.summary["pretrain"]["loaded"] is False
    # the final model holds the pretrained tower (frozen in stage 2, so exactly the stage's weights)
    tower = load_file(str(result.final_dir / "vision_tower.safetensors"))
    staged = load_file(str(stage / "weights.safetensors"))
    for k, v in tower.items():
        assert torch.equal(v, staged[f"vision_tower.{k}"]), k
    # the same run restarted from its middle checkpoint loads the stage and ends bit-identical
    final_a = load_file(str(result.final_dir / "adapter" / "adapter_model.safetensors"))
    b = _stage_recipe(tiny_recipe, tmp_path / "b", dataset_dir, max_steps=6, save_steps=3)
    train(b)
    (tmp_path / "b" / "final").rename(tmp_path / "b" / "final_straight")
    resumed = train(b, resume=str(tmp_path / "b" / "checkpoint-3"))
    assert resumed.summary["pretrain"]["loaded"] is True
    final_b = load_file(str(resumed.final_dir / "adapter" / "adapter_model.safetensors"))
    for k, v in final_a.items():
        assert torch.equal(v, final_b[k]), k
    # other settings in the same output directory are refused, naming the directory
    other = _stage_recipe(tiny_recipe, tmp_path / "b", dataset_dir, steps=5, max_steps=6, save_steps=3)
    with pytest.raises(ValueError, match="made with other pretrain settings"):
        train(other, resume=str(tmp_path / "b" / "checkpoint-3"))


def test_recipe_section_is_strict(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text("model: {architecture: tiny_conv}\npretrain: {steps: 10, batchsize: 4}\n")
    with pytest.raises(ConfigError, match="pretrain.batchsize"):
        load_recipe(path)
    path.write_text("model: {architecture: tiny_conv}\npretrain: {steps: -1}\n")
    with pytest.raises((ConfigError, ValueError), match="pretrain.steps must be >= 0"):
        load_recipe(path)


@pytest.mark.parametrize("train_tower", [True, False])
def test_a_pretrained_tower_the_stage_trains_is_saved_and_a_frozen_one_is_referenced(tmp_path, dataset_dir,
                                                                                    train_tower):
    """A tower loaded from its weights file (here a synthetic one) and changed by the first stage must be
    saved with the model: a directory that named the file would reopen the untrained tower."""
    from safetensors.torch import save_file

    from cleanmap_train.model import load_architecture

    torch.manual_seed(0)
    arch = load_architecture("tiny_conv", {"vision": {"image_size": 64, "frozen": True}})
    weights = tmp_path / "tower.safetensors"
    save_file(CleanMapModel.from_config(arch).vision_tower.state_dict(), str(weights))
    arch.vision.pretrained_path = str(weights)
    model = CleanMapModel.from_config(arch, init="pretrained_tower")
    ds = datasets.load_from_disk(str(dataset_dir))
    section = PretrainSection(steps=3, batch_size=4, lr=3e-3, logging_steps=1, train_tower=train_tower)
    if not train_tower:
        from cleanmap_train.model.vision import tower_tokens

        x = torch.stack([model.image_transform(ds[i]["image"]) for i in range(len(ds))])
        with torch.no_grad():
            features = tower_tokens(model.vision_tower, x, model.config.vision)[:, None]
        pretrain_tower(model, ds, ("blur_day",), section, seed=1, features=features)
    else:
        pretrain_tower(model, ds, ("blur_day",), section, seed=1)
    assert model.tower_trained is train_tower
    saved = model.save_pretrained(tmp_path / "m")
    weights_entry = json.loads((saved / "config.json").read_text())["weights"]
    assert (weights_entry["vision_tower"] is not None) is train_tower
    again = CleanMapModel.from_pretrained(saved)
    for k, v in model.vision_tower.state_dict().items():
        assert torch.equal(again.vision_tower.state_dict()[k], v), k
