"""Helpers shared by the data tests (imported by name; pytest puts this folder on sys.path)."""

from pathlib import Path

import numpy as np

from cleanmap_train.data.scenes import render_scene, sample_scene

REPO = Path(__file__).resolve().parents[2]
REAL = REPO / "fixtures" / "real_images"
TUSIMPLE_IMAGES = REAL / "tusimple_lanenet" / "image"
TUSIMPLE_MASKS = REAL / "tusimple_lanenet" / "gt_binary_image"


def render(seed: int, lighting: str = "day", size: int = 96):
    """A clean procedural scene (Frame with lane mask and depth)."""
    rng = np.random.default_rng([seed, 0, 0])
    return render_scene(sample_scene(rng, lighting), size, rng)
