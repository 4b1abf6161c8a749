import numpy as np
import pytest
from fusion_helpers import s_curve_lanes, straight_lanes

from cleanmap_train.fusion import ICPConfig, icp, lane_target
from cleanmap_train.fusion.geometry import resample_polyline
from cleanmap_train.fusion.icp import apply_transform, rigid_fit_svd, rigid_transform


def _angle_deg(t):
    return float(np.degrees(np.arctan2(t[1, 0], t[0, 0])))


def _sampled(lanes, spacing, rng, noise=0.0):
    pts = np.concatenate([resample_polyline(lane.points, spacing, phase=rng.uniform(0, spacing)) for lane in lanes])
    return pts + rng.normal(0, noise, pts.shape)


@pytest.mark.parametrize("noise", [0.0, 0.03])
def test_recovers_a_known_rigid_transform_on_lane_like_data(noise):
    rng = np.random.default_rng(1)
    lanes = s_curve_lanes()
    target, normals = lane_target(lanes, 0.25)
    truth = rigid_transform(np.radians(0.8), [1.2, -0.7])  # metre-level GNSS offset, heading error
    source = apply_transform(np.linalg.inv(truth), _sampled(lanes, 0.5, rng, noise))
    r = icp(source, target, normals)
    err = r.transform @ np.linalg.inv(truth)
    assert np.linalg.norm(err[:2, 2]) < 0.01  # < 1 cm
    assert abs(_angle_deg(err)) < 0.05  # < 0.05 degrees
    assert r.converged and r.fitness == 1.0 and not r.degenerate
    assert r.inlier_rmse == pytest.approx(noise, abs=0.005)


def test_point_to_line_beats_point_to_point_on_long_parallel_lanes():
    """Straight parallel 120 m lanes, target sampled every 5 m (Lanelet2-like vertex spacing),
    lane points with 5 cm noise, GNSS-like offsets: 10 seeded cases."""
    stats = {"point_to_line": [], "point_to_point": []}
    for seed in range(10):
        rng = np.random.default_rng(seed)
        lanes = straight_lanes(length=120.0)
        target, normals = lane_target(lanes, 5.0)
        truth = rigid_transform(np.radians(rng.uniform(-1, 1)), [rng.uniform(-2, 2), rng.uniform(-0.8, 0.8)])
        source = apply_transform(np.linalg.inv(truth), _sampled(lanes, 0.5, rng, 0.05))
        for method in stats:
            r = icp(source, target, normals, config=ICPConfig(method=method, max_iterations=30))
            err = r.transform @ np.linalg.inv(truth)
            # along-road drift: how far the estimate moved along x from the initial guess (identity)
            stats[method].append((r.converged, abs(_angle_deg(err)), abs(err[1, 2]), r.degenerate,
                                  abs(r.translation[0]), r.inlier_rmse))
    p2l, p2p = (np.array(stats[m], float) for m in ("point_to_line", "point_to_point"))
    assert p2l[:, 0].all()  # point-to-line always converges
    assert p2l[:, 1].mean() < 0.5 * p2p[:, 1].mean()  # rotation error less than half
    assert p2l[:, 1].max() < 0.02 and p2l[:, 2].max() < 0.01  # degrees, metres (lateral)
    # the along-road translation is unobservable: detected and (nearly) left at its initial value,
    # while point-to-point slides along the road following the 5 m vertex spacing
    assert p2l[:, 3].all()
    assert p2l[:, 4].max() < 0.1 < 0.2 < p2p[:, 4].max()
    # the point-to-line residual measures the lane noise; point-to-point's the vertex spacing
    assert p2l[:, 5].mean() == pytest.approx(0.05, abs=0.005)
    assert p2p[:, 5].mean() > 20 * p2l[:, 5].mean()


def test_degeneracy_is_reported_with_the_along_road_direction():
    rng = np.random.default_rng(0)
    lanes = straight_lanes()
    target, normals = lane_target(lanes, 1.0)
    r = icp(_sampled(lanes, 0.5, rng) + [1.5, 0.4], target, normals)
    assert r.degenerate
    assert abs(r.weak_direction[0]) == pytest.approx(1.0, abs=1e-6)  # tx
    assert r.translation[1] == pytest.approx(-0.4, abs=1e-6)
    curved = s_curve_lanes()
    t2, n2 = lane_target(curved, 0.5)
    assert not icp(_sampled(curved, 0.5, rng), t2, n2).degenerate


def test_gate_and_trimming_reject_false_fragments():
    rng = np.random.default_rng(2)
    lanes = s_curve_lanes()
    target, normals = lane_target(lanes, 0.25)
    truth = rigid_transform(np.radians(0.3), [0.8, 0.5])
    clean = _sampled(lanes, 0.5, rng, 0.02)
    junk = np.column_stack([rng.uniform(0, 80, 150), rng.uniform(-8, 14, 150)])  # 15 % outliers
    source = apply_transform(np.linalg.inv(truth), np.concatenate([clean, junk]))
    r = icp(source, target, normals, config=ICPConfig(trim_fraction=0.8))
    err = r.transform @ np.linalg.inv(truth)
    assert np.linalg.norm(err[:2, 2]) < 0.02 and abs(_angle_deg(err)) < 0.05
    assert r.fitness < 1.0


def test_rigid_fit_svd_is_exact():
    rng = np.random.default_rng(4)
    p = rng.normal(0, 10, (20, 2))
    t = rigid_transform(np.radians(33), [4.0, -2.0])
    np.testing.assert_allclose(rigid_fit_svd(p, apply_transform(t, p)), t, atol=1e-12)


def test_bad_inputs_give_clear_errors():
    target, normals = lane_target(straight_lanes(), 1.0)
    with pytest.raises(ValueError, match="source has 0 point"):
        icp(np.zeros((0, 2)), target, normals)
    with pytest.raises(ValueError, match="source has 1 point"):
        icp([[0.0, 0.0]], target, normals)
    with pytest.raises(ValueError, match="target has 0 point"):
        icp(np.zeros((5, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="needs target normals"):
        icp(np.zeros((5, 2)), target)
    with pytest.raises(ValueError, match="row 1 is not finite"):
        icp([[0.0, 0.0], [np.nan, 1.0], [2.0, 2.0]], target, normals)
    far = icp(np.full((5, 2), 500.0) + np.arange(5)[:, None], target, normals)  # nothing inside the gate
    assert far.fitness == 0.0 and far.iterations == 0 and np.allclose(far.transform, np.eye(3))
