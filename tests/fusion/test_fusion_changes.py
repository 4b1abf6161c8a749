import numpy as np
import pytest
from fusion_helpers import straight_lanes

from cleanmap_train.fusion import (
    POLICIES,
    ChangeConfig,
    LaneLine,
    LinkArea,
    LocalMap,
    MapChange,
    average_mapping_error,
    change_scores,
    fuse_link_area,
    modify_prior,
    update_map,
)
from cleanmap_train.fusion.changes import add_lane_between, delete_lane, midpoint_polyline, shift_lane
from cleanmap_train.fusion.geometry import resample_polyline
from cleanmap_train.fusion.icp import apply_transform, rigid_transform


def _constructed():
    gt = straight_lanes()  # L0..L3 at y = 0, 3.5, 7, 10.5
    prior = shift_lane(gt, "L1", [0.0, 0.7])
    prior = delete_lane(prior, "L2")
    prior = add_lane_between(prior, "L0", "L1", 0.2, "fake", min_separation=2.5, max_separation=6.0)
    expected = [MapChange("shift", "L1", offset=(0.0, -0.7)), MapChange("add", "L2", geometry=gt[2].points),
                MapChange("delete", "fake")]
    return gt, prior, expected


def test_change_operations():
    gt, prior, _ = _constructed()
    assert [lane.id for lane in prior] == ["L0", "L1", "L3", "fake"]
    assert np.allclose(prior[1].points[:, 1], 4.2)
    # midpoint of y=0 and y=4.2 is 2.1, plus the 0.2 offset along the normal
    assert np.allclose(prior[3].points[:, 1], 2.3) and prior[3].length == pytest.approx(60.0, abs=2.0)
    assert midpoint_polyline(gt[0].points, gt[3].points, max_separation=6.0) is None  # 10.5 m apart
    with pytest.raises(KeyError, match="no lane with id 'nope'"):
        delete_lane(gt, "nope")


def test_shift_delete_add_detected_in_a_constructed_case():
    gt, prior, expected = _constructed()
    observed = np.concatenate([lane.sample(0.5) for lane in gt])
    res = update_map(prior, gt, observed)
    kinds = sorted((c.kind, c.lane_id) for c in res.changes)
    assert kinds == [("add", "added:0"), ("delete", "fake"), ("shift", "L1")]
    shift = next(c for c in res.changes if c.kind == "shift")
    assert shift.offset == pytest.approx((0.0, -0.7), abs=1e-9)
    assert res.status == {"L0": "unchanged", "L1": "shifted", "L3": "unchanged", "fake": "deleted", "added:0": "added"}
    assert average_mapping_error(res.lanes, gt) == pytest.approx(0.0, abs=1e-9)
    s = change_scores(res.changes, expected)
    assert s["precision"] == 1.0 and s["recall"] == 1.0
    assert s["per_kind"]["add"] == {"detected": 1, "correct": 1, "expected": 1, "found": 1}


def test_unobserved_lanes_are_kept_and_wrong_changes_lower_precision():
    gt, prior, expected = _constructed()
    observed = np.concatenate([gt[0].sample(0.5), gt[1].sample(0.5)])  # only the two lower lanes seen
    res = update_map(prior, gt[:2], observed)
    assert res.status["L3"] == "unobserved" and "L3" in [lane.id for lane in res.lanes]
    wrong = [MapChange("delete", "L0"), MapChange("shift", "L1", offset=(0, -0.7))]
    s = change_scores(wrong, expected)
    assert s["precision"] == 0.5 and s["recall"] == pytest.approx(1 / 3)
    assert change_scores([], expected)["precision"] is None and change_scores([], [])["recall"] is None


def test_update_with_nothing_fused_keeps_the_prior():
    gt, prior, _ = _constructed()
    res = update_map(prior, [], np.zeros((0, 2)))
    assert res.changes == [] and [lane.id for lane in res.lanes] == [lane.id for lane in prior]


def test_modify_prior_records_what_the_update_must_undo():
    gt = straight_lanes(offsets=(0.0, 3.5, 7.0, 10.5, 14.0))
    prior, expected = modify_prior(gt, np.random.default_rng(0), ChangeConfig())
    kinds = sorted(c.kind for c in expected)
    assert kinds == ["add", "delete", "shift"]
    ids = {c.kind: c.lane_id for c in expected}
    assert ids["add"] not in [lane.id for lane in prior]  # deleted from the prior: the update must add it
    assert ids["delete"].startswith("prior_added")  # a midpoint line the update must delete
    shifted = next(lane for lane in prior if lane.id == ids["shift"])
    original = next(lane for lane in gt if lane.id == ids["shift"])
    d = np.abs(shifted.points[:, 1] - original.points[:, 1])
    assert 0.5 <= d.min() and d.max() <= 1.0 and np.ptp(d) < 1e-9
    fake = next(lane for lane in prior if lane.id == ids["delete"])
    assert 0.1 <= np.min(np.abs((fake.points[:, 1] % 3.5) - 1.75)) <= 0.3
    single, none = modify_prior(gt[:1], np.random.default_rng(0))  # one lane: no pair to add between,
    assert [c.kind for c in none] == ["add"] and single == []  # it can only be deleted


def test_pipeline_detects_changes_through_icp_and_fusion():
    """GT -> modified prior; four good local maps with GNSS-like rigid errors -> seq3 update."""
    rng = np.random.default_rng(5)
    gt = straight_lanes(offsets=(0.0, 3.5, 7.0, 10.5, 14.0))
    gt = [LaneLine(lane.id, lane.points + [0.0, 0.02 * lane.points[0, 0]]) for lane in gt]  # not axis-aligned
    prior = shift_lane(gt, "L1", [0.0, 0.8])
    prior = delete_lane(prior, "L3")
    prior = add_lane_between(prior, "L0", "L1", -0.2, "fake")
    maps = []
    for k in range(4):
        p = np.concatenate([resample_polyline(lane.points, 0.5, phase=rng.uniform(0, 0.5)) for lane in gt])
        p = p + rng.normal(0, 0.05, p.shape)
        p = apply_transform(rigid_transform(np.radians(rng.normal(0, 0.3)), rng.normal(0, 0.8, 2)), p)
        idx = np.minimum((np.arange(len(p)) * 10) // len(p), 9)
        maps.append(LocalMap(f"m{k}", "A", p, idx, np.full(10, 8.5 - k)))
    expected = [MapChange("shift", "L1"), MapChange("add", "L3", geometry=gt[3].points), MapChange("delete", "fake")]
    area = LinkArea("A", prior, maps, gt, expected_changes=expected)
    r = fuse_link_area(area, POLICIES["seq3"])
    assert r.selected == ["m0", "m1", "m2"]
    assert r.changes["precision"] == 1.0 and r.changes["recall"] == 1.0
    assert r.metrics["ame"] < 0.1 and r.metrics["coverage"] > 0.9
    assert r.metrics_updated["ame"] < 0.1
