"""Shared fixtures of the data tests: rendered frames, a small synthetic dataset, real fixtures."""

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("WANDB_MODE", "offline")

from cleanmap_train.data.scenes import render_scene, sample_scene  # noqa: E402
from cleanmap_train.data.synth import generate_dataset  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
REAL = REPO / "fixtures" / "real_images"
TUSIMPLE_IMAGES = REAL / "tusimple_lanenet" / "image"
TUSIMPLE_MASKS = REAL / "tusimple_lanenet" / "gt_binary_image"


def render(seed: int, lighting: str = "day", size: int = 96):
    rng = np.random.default_rng([seed, 0, 0])
    return render_scene(sample_scene(rng, lighting), size, rng)


@pytest.fixture(scope="session")
def day_frame():
    """A clear daytime scene at 96 px whose clean visibility is 10."""
    return render(11)


@pytest.fixture(scope="session")
def small_ds():
    """16 synthetic rows at 64 px, seed 5 (every condition twice, clear_day more often)."""
    return generate_dataset(16, 5, 64)
