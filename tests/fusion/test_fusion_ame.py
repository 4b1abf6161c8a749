import math

import numpy as np
import pytest
from fusion_helpers import s_curve_lanes, straight_lanes

from cleanmap_train.fusion import LaneLine, average_mapping_error, lateral_errors, mapping_metrics


def test_ground_truth_against_itself_is_zero():
    for gt in (straight_lanes(), s_curve_lanes()):
        m = mapping_metrics(gt, gt)
        assert m["ame"] == pytest.approx(0.0, abs=1e-9)
        assert m["coverage"] == 1.0 and m["chamfer"] == pytest.approx(0.0, abs=1e-9)


def test_lateral_shift_of_0_3_m_gives_0_3():
    gt = straight_lanes()
    shifted = [lane.translated([0.0, 0.3]) for lane in gt]
    assert average_mapping_error(shifted, gt) == pytest.approx(0.3, abs=1e-12)
    m = mapping_metrics(shifted, gt)
    assert all(v["rmse"] == pytest.approx(0.3) for v in m["per_lane"].values())
    assert m["coverage"] == 1.0  # 0.3 m is within the 0.5 m coverage radius
    curved = s_curve_lanes()
    normal_shift = []
    for lane in curved:
        t = np.gradient(lane.points, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        normal_shift.append(LaneLine(lane.id, lane.points + 0.3 * np.column_stack([-t[:, 1], t[:, 0]])))
    assert average_mapping_error(normal_shift, curved) == pytest.approx(0.3, abs=0.002)


def test_perpendicular_distance_not_vertex_distance():
    gt = [LaneLine("sparse", [[0.0, 0.0], [50.0, 0.0], [100.0, 0.0]])]  # vertices 50 m apart
    pts = np.column_stack([np.arange(1.0, 100.0), np.full(99, 0.2)])
    d, lane = lateral_errors(pts, gt)
    assert np.allclose(d, 0.2) and (lane == 0).all()
    assert average_mapping_error(pts, gt) == pytest.approx(0.2)


def test_coverage_and_chamfer_expose_a_tiny_map():
    gt = straight_lanes(offsets=(0.0, 3.5))  # two 60 m lanes
    half = [LaneLine("h", gt[0].points[: len(gt[0].points) // 2 + 1])]  # the first 30 m of one lane
    m = mapping_metrics(half, gt)
    assert m["ame"] == pytest.approx(0.0, abs=1e-12)
    # 61 of 242 GT samples (0.5 m) lie on the recovered 30 m, 4 more within the 2 m end overshoot
    assert m["coverage"] == pytest.approx(65 / 242)
    assert m["chamfer"] > 1.0
    assert set(m["per_lane"]) == {"L0"}


def test_along_road_overshoot_is_not_lateral_error():
    gt = straight_lanes(offsets=(0.0,))  # x in [-30, 30]
    slid = [gt[0].translated([1.5, 0.1])]  # along-road registration error 1.5 m, lateral 0.1 m
    assert average_mapping_error(slid, gt) == pytest.approx(0.1)
    far = [gt[0].translated([10.0, 0.1])]  # 10 m past the end: counts as distance to the end point
    assert average_mapping_error(far, gt) > 1.0


def test_empty_map_and_empty_ground_truth():
    gt = straight_lanes()
    m = mapping_metrics([], gt)
    assert math.isnan(m["ame"]) and m["coverage"] == 0.0 and m["n_points"] == 0 and math.isnan(m["chamfer"])
    assert math.isnan(average_mapping_error([], gt))
    with pytest.raises(ValueError, match="ground truth has no lane lines"):
        average_mapping_error(gt, [])
