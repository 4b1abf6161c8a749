"""Shared fixtures of the training tests: a small synthetic dataset and a tiny recipe."""

from __future__ import annotations

import os

import pytest

from cleanmap_train.config import from_dict
from cleanmap_train.data.synth import generate_dataset
from cleanmap_train.train.recipe import TrainRecipe

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory):
    """40 synthetic images of 64 px (the data engineer's generator), saved with save_to_disk."""
    path = tmp_path_factory.mktemp("data") / "synth40"
    generate_dataset(40, seed=3, image_size=64).save_to_disk(str(path))
    return path


def _tiny_recipe(output_dir, dataset_dir, **run) -> TrainRecipe:
    """tiny_conv at 64 px (one merged visual token), frozen tower, LoRA + projector only."""
    data = {
        "model": {"architecture": "tiny_conv", "init": "random",
                  "overrides": {"vision": {"image_size": 64}}},
        "data": {"path": str(dataset_dir), "tasks": ["visibility", "lane_clarity"], "eval_fraction": 0.2,
                 "eval_max_rows": 3},
        "optim": {"lr": 3e-3, "weight_decay": 0.01, "warmup_ratio": 0.1},
        "run": {"output_dir": str(output_dir), "seed": 7, "batch_size": 8, "mixed_precision": "no",
                "logging_steps": 2, "progress_bar": False, "eval_batch_size": 8,
                # one thread: OpenMP spin-waiting makes 2 threads on 2 shared cores many times slower
                "cpu_threads": 1, **run},
    }
    return from_dict(TrainRecipe, data)


@pytest.fixture
def tiny_recipe():
    """``tiny_recipe(output_dir, dataset_dir, **run_fields) -> TrainRecipe``."""
    return _tiny_recipe
