"""The training-kind registry: a kind's section is parsed through it, the loop asks it for the
kind's parts, and the distillation kind arrives through its entry point."""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml

from cleanmap_train.config import ConfigError, from_dict
from cleanmap_train.train import kinds, load_recipe, train
from cleanmap_train.train.kinds import TrainingKind, TrainParts, get_kind, register_kind, registered_kinds
from cleanmap_train.train.recipe import TrainRecipe, recipe_class, recipe_from_dict


@dataclass
class ToySection:
    """The section of the toy kind."""

    width: int = 3
    target: float = 1.0

    def __post_init__(self):
        if self.width < 1:
            raise ValueError(f"toy.width must be >= 1, got {self.width}")


class ToyModel(torch.nn.Module):
    """A linear map trained towards a constant, with the surface the loop needs."""

    def __init__(self, width: int, target: float):
        super().__init__()
        self.lin = torch.nn.Linear(width, 1)
        self.target = target

    def forward(self, pixel_values):
        return SimpleNamespace(loss=((self.lin(pixel_values) - self.target) ** 2).mean())

    def save_pretrained(self, directory):
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "config.json").write_text(json.dumps({"model_type": "toy"}))
        torch.save(self.state_dict(), directory / "weights.pt")


def build_toy_parts(recipe, accelerator) -> TrainParts:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(16, recipe.toy.width, generator=g)
    examples = [{"pixel_values": row} for row in x]
    model = ToyModel(recipe.toy.width, recipe.toy.target)

    def evaluate(model, dataset, batch_size, accelerator):
        with torch.no_grad():
            return {"eval_loss": float(model(torch.stack([e["pixel_values"] for e in dataset])).loss)}

    return TrainParts(model, examples[:12], examples[12:], evaluate)


@pytest.fixture
def toy_kind(monkeypatch):
    """The ``toy`` kind, registered for one test."""
    monkeypatch.setattr(kinds, "_KINDS", dict(kinds._KINDS))
    recipe_class.cache_clear()
    yield register_kind("toy", ToySection, build_toy_parts)
    recipe_class.cache_clear()


def _toy_recipe(tmp_path, **toy) -> dict:
    return {"kind": "toy", "toy": toy, "model": {"architecture": "none"},
            "data": {"path": str(tmp_path)},
            "optim": {"lr": 0.1, "warmup_ratio": 0.0, "schedule": "constant"},
            "run": {"output_dir": str(tmp_path / "run"), "max_steps": 3, "batch_size": 4, "logging_steps": 1,
                    "mixed_precision": "no", "progress_bar": False, "cpu_threads": 1}}


def test_a_kind_section_is_parsed_through_the_registry(toy_kind, tmp_path):
    r = recipe_from_dict(_toy_recipe(tmp_path, width=5))
    assert isinstance(r, TrainRecipe) and type(r) is recipe_class("toy") and r.toy == ToySection(5, 1.0)
    assert pickle.loads(pickle.dumps(r)) == r
    with pytest.raises(ConfigError, match=r"toy\.widht: unknown key"):
        recipe_from_dict(_toy_recipe(tmp_path, widht=5))
    with pytest.raises(ConfigError, match="toy.width must be >= 1, got 0"):
        recipe_from_dict(_toy_recipe(tmp_path, width=0))
    with pytest.raises(ConfigError, match="toy: the toy: section applies only to a kind: toy recipe"):
        recipe_from_dict({**_toy_recipe(tmp_path), "kind": "mllm"})
    with pytest.raises(ConfigError, match="toy: required key is missing"):
        recipe_from_dict({k: v for k, v in _toy_recipe(tmp_path).items() if k != "toy"})
    with pytest.raises(ValueError, match="build it with load_recipe or recipe_from_dict"):
        from_dict(TrainRecipe, {"kind": "toy", "model": {"architecture": "none"}})


def test_the_loop_asks_the_registry_for_the_parts(toy_kind, tmp_path):
    result = train(recipe_from_dict(_toy_recipe(tmp_path, width=4, target=2.0)))
    assert (result.global_step, result.total_steps) == (3, 3)
    assert json.loads((result.final_dir / "config.json").read_text()) == {"model_type": "toy"}
    assert set(result.eval_metrics) == {"eval_loss"}
    saved = yaml.safe_load((tmp_path / "run" / "recipe.yaml").read_text())
    assert saved["kind"] == "toy" and saved["toy"] == {"width": 4, "target": 2.0}


def test_unknown_kinds_and_bad_registrations():
    with pytest.raises(ConfigError, match=r"kind: 'nope' is not a training kind \(known: .*distill.*mllm"):
        get_kind("nope")
    with pytest.raises(TypeError, match="build_parts is required"):
        TrainingKind("other")
    with pytest.raises(TypeError, match="section_cls must be a dataclass"):
        TrainingKind("other", dict, build_toy_parts)
    with pytest.raises(ValueError, match="already registered"):
        register_kind("mllm", ToySection, build_toy_parts)


def test_distill_arrives_through_its_entry_point(monkeypatch):
    monkeypatch.setattr(kinds, "_KINDS", {k: v for k, v in kinds._KINDS.items() if k != "distill"})
    assert "distill" in registered_kinds()
    kind = get_kind("distill")
    from cleanmap_train.distill.config import DistillSection
    from cleanmap_train.distill.kind import DISTILL_KIND

    assert kind is DISTILL_KIND and kind.section_cls is DistillSection


def test_mllm_recipes_stay_plain():
    r = load_recipe(Path(__file__).resolve().parents[2] / "recipes" / "tiny_cpu.yaml")
    assert type(r) is TrainRecipe and r.kind == "mllm" and not hasattr(r, "distill")
