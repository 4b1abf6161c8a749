"""Counterfactual edits and their counts, and the pair check against a measured reference
(exact values on hand-made inputs)."""

from __future__ import annotations

import numpy as np
import pytest

from cleanmap_train.evaluation.counterfactual import (
    CONTRAST_KEEPING,
    PAINT_REMOVED,
    apply_edit,
    bright_sky,
    counterfactual_summary,
    edit_plan,
    gain,
    gamma,
    white_balance,
)
from cleanmap_train.evaluation.ordering import measured_order


def test_photometric_edits_do_what_they_say():
    img = np.array([[[100, 150, 200], [0, 255, 40]]], np.uint8)
    assert gain(img, 0.5).tolist() == [[[50, 75, 100], [0, 128, 20]]]
    assert gain(img, 2.0)[0, 0].tolist() == [200, 255, 255]  # clipped
    g = gamma(img, 2.0)[0, 0]
    assert g.tolist() == [round(255 * (100 / 255) ** 2), round(255 * (150 / 255) ** 2), round(255 * (200 / 255) ** 2)]
    assert white_balance(img, (1.0, 1.0, 0.5))[0, 0].tolist() == [100, 150, 100]
    with pytest.raises(ValueError, match="uint8 RGB"):
        gain(img.astype(np.float32), 1.0)


def test_bright_sky_leaves_the_road_untouched():
    img = np.full((50, 10, 3), 60, np.uint8)
    out = bright_sky(img, horizon=20.0)
    assert np.array_equal(out[20:], img[20:])  # rows at and below the horizon
    assert out[0, 0, 0] == round(255 * (60 / 255 * 0.4 + 0.6))
    assert (np.diff(out[:21, 0, 0].astype(int)) <= 0).all()  # fades towards the horizon


def test_edit_plan_rotates_edits_and_adds_paint_removal_where_there_is_a_mask():
    names = list(CONTRAST_KEEPING)
    plan = edit_plan(["a", "b", "c"], {"a": True, "c": True}, per_photo=2)
    assert plan == [("a", names[0]), ("a", names[1]), ("a", PAINT_REMOVED), ("b", names[2]), ("b", names[3]),
                    ("c", names[4]), ("c", names[5]), ("c", PAINT_REMOVED)]
    many = edit_plan([str(i) for i in range(14)], {}, per_photo=1)
    assert [e for _, e in many] == names * 2  # every edit equally often
    with pytest.raises(ValueError, match="per_photo must be in 1..7"):
        edit_plan(["a"], {}, per_photo=0)


def test_apply_edit_names_unknown_edits_and_needs_a_mask_for_paint_removal():
    img = np.full((8, 8, 3), 90, np.uint8)
    assert np.array_equal(apply_edit("warm", img, 3.0), white_balance(img, (1.1, 1.0, 0.85)))
    with pytest.raises(ValueError, match="unknown counterfactual edit 'blur'"):
        apply_edit("blur", img, 3.0)
    with pytest.raises(ValueError, match="needs the photo's paint mask"):
        apply_edit(PAINT_REMOVED, img, 3.0)


def test_counterfactual_summary_counts_on_hand_made_scores():
    base = {"a": 6.0, "b": 4.0}
    edited = {("a", "gain_0.8"): 5.5, ("b", "gain_0.8"): 2.0, ("a", "warm"): 7.0,
              ("a", PAINT_REMOVED): 6.0, ("b", PAINT_REMOVED): 1.0}
    s = counterfactual_summary(base, edited)
    assert list(s) == ["gain_0.8", "warm", "contrast_kept", PAINT_REMOVED]
    assert s["gain_0.8"] == {"n": 2, "within": 0.5, "lower": 1.0, "higher": 0.0, "mean_delta": pytest.approx(-1.25)}
    assert s["warm"]["within"] == 1.0 and s["warm"]["higher"] == 1.0  # +1 is within the tolerance of 1
    assert s["contrast_kept"]["n"] == 3 and s["contrast_kept"]["within"] == pytest.approx(2 / 3)
    assert s[PAINT_REMOVED]["lower"] == 0.5 and s[PAINT_REMOVED]["mean_delta"] == pytest.approx(-1.5)
    with pytest.raises(ValueError, match="no score of the unedited photo 'z'"):
        counterfactual_summary(base, {("z", "warm"): 1.0})


def test_measured_order_counts_only_pairs_past_the_margin():
    pairs = [(9, 7.0, 3, 4.0),   # measured clearer scores higher: ordered
             (3, 5.0, 9, 6.0),   # the second is measured clearer and scores higher: ordered
             (9, 5.0, 6, 5.0),   # tied
             (8, 2.0, 5, 6.0),   # reversed
             (9, 1.0, 8, 9.0)]   # closer than 2: left out
    o = measured_order(pairs)
    assert (o["n_pairs"], o["ordered"], o["tied"], o["reversed"], o["n_below_margin"]) == (4, 2, 1, 1, 1)
    assert o["share_ordered"] == 0.5 and o["concordance"] == pytest.approx(2.5 / 4)
    assert measured_order(pairs, margin=4)["n_pairs"] == 2
    assert measured_order([])["share_ordered"] is None
