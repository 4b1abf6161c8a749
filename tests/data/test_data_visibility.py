"""The visibility label measured from pixels."""

import cv2
import numpy as np
import pytest
from data_helpers import render

from cleanmap_train.data.degrade import apply_operator
from cleanmap_train.data.visibility import (
    CONTRAST_HIGH,
    CONTRAST_LOW,
    lane_length_fraction,
    measure_visibility,
    tile_size,
)


def toy(lane_value: float, road_value: float = 0.35, size: int = 96):
    """Two vertical lane stripes (3 px wide) on a uniform road; values are sRGB fractions."""
    img = np.full((size, size, 3), round(road_value * 255), np.uint8)
    mask = np.zeros((size, size), bool)
    for x in (30, 62):
        mask[10:90, x:x + 3] = True
    img[mask] = round(lane_value * 255)
    return img, mask


def lab_delta(a: float, b: float) -> float:
    px = np.array([[[a, a, a], [b, b, b]]], np.float32)
    lab = cv2.cvtColor(px, cv2.COLOR_RGB2Lab)
    return float(np.linalg.norm(lab[0, 0] - lab[0, 1]))


def test_toy_lanes_follow_the_formula():
    img, mask = toy(0.9)
    m = measure_visibility(img, mask)
    assert m.score == 10 and m.mean_quality == pytest.approx(1.0) and m.visible_fraction == 1.0
    assert m.median_contrast == pytest.approx(lab_delta(0.9, 0.35), abs=1.0)
    # a contrast halfway between the thresholds gives S_L = 5 (uniform paint: no clutter)
    target = (CONTRAST_LOW + CONTRAST_HIGH) / 2
    lane = min(np.linspace(0.35, 0.6, 400), key=lambda v: abs(lab_delta(v, 0.35) - target))
    img, mask = toy(float(lane))
    assert measure_visibility(img, mask).score == 5
    img, mask = toy(0.37)  # dE about 1.5, below CONTRAST_LOW
    m = measure_visibility(img, mask)
    assert m.score == 0 and m.visible_fraction == 0.0


def test_score_falls_with_contrast():
    scores = [measure_visibility(*toy(v)).score for v in (0.9, 0.5, 0.45, 0.41, 0.36)]
    assert scores == sorted(scores, reverse=True) and scores[0] == 10 and scores[-1] == 0


def test_clean_scenes_score_high():
    scores = [measure_visibility(f.image, f.lane_mask).score for f in (render(s) for s in range(8, 14))]
    assert min(scores) >= 8 and np.mean(scores) >= 9


def test_fully_occluded_and_fogged_score_low(day_frame):
    covered = day_frame.image.copy()
    road = np.median(day_frame.image[day_frame.road_region()], axis=0)
    paint = cv2.dilate(day_frame.lane_mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0  # + anti-aliased rim
    covered[paint] = road  # the paint painted over with the road colour
    assert measure_visibility(covered, day_frame.lane_mask).score <= 1
    truck = day_frame.image.copy()
    truck[int(day_frame.horizon_row()) - 5:, :] = (200, 30, 30)  # a red wall in front of the camera
    assert measure_visibility(truck, day_frame.lane_mask).score == 0
    fogged = apply_operator(day_frame, "fog", 10, np.random.default_rng(0))
    # dense fog (meteorological visibility ~10 m) leaves only the nearest metres of paint
    assert measure_visibility(day_frame.image, day_frame.lane_mask).score == 10
    assert measure_visibility(fogged.image, day_frame.lane_mask).score <= 2
    noise = np.random.default_rng(0).integers(0, 256, day_frame.image.shape, dtype=np.uint8)
    assert measure_visibility(noise, day_frame.lane_mask).score <= 1


def test_lane_length_fraction_counts_tiles(day_frame):
    mask = day_frame.lane_mask
    assert lane_length_fraction(mask, np.zeros_like(mask)) == 0.0
    assert lane_length_fraction(mask, np.ones_like(mask)) == 1.0
    left = np.zeros_like(mask)
    left[:, : mask.shape[1] // 2] = True
    rows, cols = np.nonzero(mask)
    assert lane_length_fraction(mask, left) == pytest.approx(np.mean(cols < mask.shape[1] // 2), abs=0.2)
    assert tile_size((96, 96)) == 4 and tile_size((448, 448)) == 19


def test_bad_masks_are_errors(day_frame):
    with pytest.raises(ValueError, match="no lane pixels"):
        measure_visibility(day_frame.image, np.zeros(day_frame.size, bool))
    with pytest.raises(ValueError, match="does not match"):
        measure_visibility(day_frame.image, np.ones((10, 10), bool))
    with pytest.raises(ValueError, match="RGB"):
        measure_visibility(day_frame.image[..., 0], day_frame.lane_mask)
