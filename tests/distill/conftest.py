"""Fixtures of the distillation tests: a tiny random teacher, a small synthetic dataset, one short run.

The teacher is the tiny_conv layout shrunk further (a half-width resnet10t at 64 px, a one-layer
LLaMA of width 64) and
scores the clear_day factors, so filling its cache for 40 images takes a few seconds on a CPU.
The distillation run goes through the real entry point (``cleanmap train``) and is shared by the
resume, export and scoring tests.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
# one intra-op thread: OpenMP spin-waiting makes 2 threads on 2 shared cores many times slower
torch.set_num_threads(1)

from distill_helpers import IMAGE_SIZE, make_teacher, train_cli  # noqa: E402


@pytest.fixture(scope="session")
def teacher_dir(tmp_path_factory) -> Path:
    """An exported-style tiny random teacher directory."""
    return make_teacher(tmp_path_factory.mktemp("teacher") / "teacher")


@pytest.fixture(scope="session")
def synth_dir(tmp_path_factory) -> Path:
    """40 synthetic images at 64 px (seed 0), saved with save_to_disk."""
    from cleanmap_train.data.synth import generate_dataset

    d = tmp_path_factory.mktemp("data") / "synth"
    generate_dataset(40, seed=0, image_size=IMAGE_SIZE).save_to_disk(str(d))
    return d


@pytest.fixture(scope="session")
def distill_run(tmp_path_factory, teacher_dir, synth_dir) -> Path:
    """``cleanmap train --config recipes/distill_student.yaml`` for 6 steps (2 epochs); returns OUTPUT_DIR."""
    out = tmp_path_factory.mktemp("distill") / "run"
    assert train_cli(out, teacher_dir, synth_dir) == 0
    return out
