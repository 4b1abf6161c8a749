"""Measured labels of degraded real copies: paint removal measures lower, a pure gain change the
same; the input-size view, the severity table and its notes, the paint-removed training copies."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from cleanmap_train.data.copy_labels import (
    PAIR_MARGIN,
    at_input_size,
    condition_lighting,
    measured_labels,
    severity_effect,
    severity_notes,
    survives_input_size,
    synthetic_severity_effect,
)
from cleanmap_train.data.paint import remove_paint
from cleanmap_train.data.photos import PhotoPair, load_photo, paint_removed_copies
from cleanmap_train.data.visibility import measure_visibility
from cleanmap_train.evaluation.counterfactual import gain


def road_photo(size: int = 96, seed: int = 0):
    """A textured grey road with two white stripes 3 px wide: (image, paint mask)."""
    rng = np.random.default_rng(seed)
    road = 0.35 + 0.03 * rng.standard_normal((size, size, 1))
    img = np.repeat(road, 3, axis=2)
    mask = np.zeros((size, size), bool)
    for x in (30, 62):
        mask[10:90, x:x + 3] = True
    img[mask] = 0.9
    return np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8), mask


def test_a_copy_with_its_paint_removed_measures_lower():
    img, mask = road_photo()
    removed = remove_paint(img, mask)
    labels = measured_labels([("photo", img, mask), ("removed", removed, mask)])
    assert labels["photo"] == 10 and labels["removed"] <= 1
    assert labels["photo"] - labels["removed"] >= PAIR_MARGIN
    # columns 10 px or more from either stripe are untouched
    far = np.repeat((np.abs(np.arange(96) - 46) > 26)[None, :], 96, axis=0)
    assert np.array_equal(removed[far], img[far])
    with pytest.raises(ValueError, match="paint mask is empty"):
        remove_paint(img, np.zeros_like(mask))
    with pytest.raises(ValueError, match="does not match the image"):
        remove_paint(img, mask[:50])


def test_a_pure_gain_change_measures_the_same():
    img, mask = road_photo()
    base = measured_labels([("photo", img, mask)])["photo"]
    for g in (0.8, 1.25):
        assert measured_labels([("gained", gain(img, g), mask)])["gained"] == base == 10
    # the same at the scorer's input side
    small = measured_labels([("a", img, mask), ("b", gain(img, 0.8), mask)], size=48)
    assert small["a"] == small["b"]


def test_input_size_view_and_errors_name_the_image():
    img, mask = road_photo()
    small, m = at_input_size(img, mask, 48)
    assert small.shape == (48, 48, 3) and m.shape == (48, 48) and m.dtype == bool
    # 3 px stripes halve to 1.5 px: coverage >= 0.3 keeps 2 columns per stripe
    assert sorted(np.flatnonzero(m.any(axis=0))) == [15, 16, 31, 32]
    thin = np.zeros((96, 96), bool)
    thin[40, 40:43] = True  # 3 pixels: less than 0.3 of any pixel at 8 px
    assert survives_input_size(mask, 48) and not survives_input_size(thin, 8) and survives_input_size(thin, None)
    same, same_mask = at_input_size(img, mask, None)
    assert same is img and same_mask is mask
    with pytest.raises(ValueError, match="^copy-7: lane mask has no lane pixels"):
        measured_labels([("copy-7", img, np.zeros_like(mask))])


def test_severity_effect_counts_and_notes_on_hand_made_rows():
    rows = [("night", 3, 9, 9), ("night", 3, 8, 7), ("night", 9, 9, 4), ("fog", 3, 9, 6), ("fog", 3, 9, 7)]
    eff = severity_effect(rows)
    assert list(eff) == ["night", "fog"] and list(eff["night"]) == ["3", "9"]
    n3 = eff["night"]["3"]
    assert n3["n"] == 2 and n3["mean_drop"] == pytest.approx(0.5) and n3["share_lowered"] == 0.0
    assert eff["night"]["9"]["share_lowered"] == 1.0 and eff["fog"]["3"]["share_lowered"] == 1.0
    syn = {"night": {"3": {"mean_drop": 3.1, "share_lowered": 0.9}}}
    notes = severity_notes(eff, syn)
    assert len(notes) == 1 and notes[0].startswith("night: at severity 3 the real copies are measured 0.5 points")
    assert "(synthetic scenes: 3.1 points, 90%)" in notes[0] and "from severity 9 on" in notes[0]


def test_condition_lighting_follows_the_condition_recipes():
    assert condition_lighting("night") == "night" and condition_lighting("fog") == "overcast"
    assert condition_lighting("illumination", {"mode": "over_exposure"}) == "day"
    assert condition_lighting("illumination", {"mode": "darkness"}) == "dusk"
    assert condition_lighting("blur_day") == "day"


def test_synthetic_severity_effect_grows_with_fog():
    eff = synthetic_severity_effect({"fog": ("fog", {})}, [3, 9], n_scenes=3, image_size=64)
    assert eff["fog"]["3"]["n"] == 3 and eff["fog"]["9"]["mean_drop"] > eff["fog"]["3"]["mean_drop"] >= 0


def test_paint_removed_training_copy_is_labelled_by_measurement(tmp_path):
    img, mask = road_photo(128)
    (tmp_path / "i").mkdir()
    (tmp_path / "m").mkdir()
    Image.fromarray(img).save(tmp_path / "i" / "p.png")
    Image.fromarray(mask.astype(np.uint8) * 255).save(tmp_path / "m" / "p.png")
    pair = PhotoPair(tmp_path / "i" / "p.png", tmp_path / "m" / "p.png")
    ds = paint_removed_copies([pair], image_size=64)
    row = ds[0]
    assert row["id"] == "p-paint-removed" and row["source"] == "degraded:p.png" and row["condition"] == "clear_day"
    assert row["degradation"] == 10 and row["occlusion"] is None and row["fog"] == 0
    photo = load_photo(pair, 64)
    assert measure_visibility(photo.image, photo.lane_mask).score - row["visibility"] >= PAIR_MARGIN
    assert row["visibility"] == measure_visibility(np.asarray(row["image"]), photo.lane_mask).score
