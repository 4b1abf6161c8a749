"""Shared fixtures of the data tests: a rendered frame and a small synthetic dataset."""

import os

import pytest

os.environ.setdefault("WANDB_MODE", "offline")

from data_helpers import render  # noqa: E402

from cleanmap_train.data.synth import generate_dataset  # noqa: E402


@pytest.fixture(scope="session")
def day_frame():
    """A clear daytime scene at 96 px whose clean visibility is 10."""
    return render(11)


@pytest.fixture(scope="session")
def small_ds():
    """16 synthetic rows at 64 px, seed 5 (every condition, clear_day three times as often)."""
    return generate_dataset(16, 5, 64)
