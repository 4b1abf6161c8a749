import numpy as np
import pytest
from fusion_helpers import straight_lanes

from cleanmap_train.fusion import (
    ConfidenceSource,
    SimulatedConfidence,
    SimulatorConfig,
    Traversal,
    simulate_local_maps,
)
from cleanmap_train.fusion.geometry import SegmentIndex
from cleanmap_train.fusion.icp import apply_transform
from cleanmap_train.fusion.simulator import draw_traversals, simulate_local_map


def test_errors_grow_as_quality_falls():
    gt = straight_lanes(offsets=(0.0, 3.5, 7.0))
    index = SegmentIndex([lane.points for lane in gt])
    stats = {}
    for q in (1.0, 0.3):
        errs, n = [], []
        for seed in range(8):
            rng = np.random.default_rng(seed)
            tr = Traversal("A", f"m{seed}", q, 10, (q,) * 10)
            sim = simulate_local_map(gt, tr, np.full(10, 10 * q), rng)
            true_frame = apply_transform(np.linalg.inv(sim.pose_error), sim.local_map.points)  # undo the pose
            errs.append(index.query(true_frame).distance)
            n.append(len(sim.local_map.points))
        d = np.concatenate(errs)
        near = d < 1.0  # lane points; the rest are false fragments
        stats[q] = (np.sqrt(np.mean(d[near] ** 2)), 1 - near.mean(), np.mean(n))
    # q = 1: point noise 5 cm and per-image offsets 3 cm -> about 6 cm lateral
    assert stats[1.0][0] == pytest.approx(np.hypot(0.05, 0.03), abs=0.01)
    assert stats[0.3][0] > 2.5 * stats[1.0][0]  # noise, offsets and the inward bias at q = 0.3
    assert stats[0.3][1] > 3 * stats[1.0][1]  # more false fragments
    assert stats[0.3][2] < stats[1.0][2]  # missed stretches


def test_pose_error_is_metre_level_and_rigid():
    gt = straight_lanes()
    rng = np.random.default_rng(0)
    sims = simulate_local_maps(gt, "A", 30, rng)
    c = np.concatenate([lane.points for lane in gt]).mean(axis=0)
    shifts = np.array([apply_transform(s.pose_error, c[None])[0] - c for s in sims])
    assert 0.6 < shifts.std() < 1.4  # per-axis sigma 1.0 m
    r = np.array([s.pose_error[:2, :2] for s in sims])
    assert np.allclose(np.einsum("nij,nkj->nik", r, r), np.eye(2))


def test_traversals_confidences_and_metadata():
    gt = straight_lanes()
    sims = simulate_local_maps(gt, "A", 5, np.random.default_rng(1), images_per_map=8)
    for s in sims:
        lm, tr = s.local_map, s.traversal
        assert lm.n_images == 8 and lm.link_area == "A" and lm.id == tr.local_map_id
        assert lm.image_index.min() >= 0 and lm.image_index.max() <= 7
        assert np.all(np.diff(lm.timestamps) > 0)
        q = np.asarray(tr.image_qualities)
        assert np.abs(lm.image_confidences - 10 * q).max() < 2.5  # N(0, 0.5) scoring noise, clipped
    assert len({s.traversal.quality for s in sims}) == 5
    again = simulate_local_maps(gt, "A", 5, np.random.default_rng(1), images_per_map=8)
    assert np.allclose(again[3].local_map.points, sims[3].local_map.points)  # seeded


class _FixedSource:
    def __init__(self, value, n=None):
        self.value, self.n = value, n

    def image_confidences(self, traversal, rng):
        return np.full(self.n or traversal.n_images, self.value)


def test_confidence_source_protocol_and_checks():
    gt = straight_lanes()
    assert isinstance(SimulatedConfidence(), ConfidenceSource) and isinstance(_FixedSource(5.0), ConfidenceSource)
    sims = simulate_local_maps(gt, "A", 2, np.random.default_rng(0), confidence_source=_FixedSource(6.5))
    assert all(s.local_map.confidence == 6.5 for s in sims)
    with pytest.raises(ValueError, match="traversal A/m0 image 0 has confidence 11.0"):
        simulate_local_maps(gt, "A", 2, np.random.default_rng(0), confidence_source=_FixedSource(11.0))
    with pytest.raises(ValueError, match="has 10 images, got confidences of shape .3,."):
        simulate_local_maps(gt, "A", 2, np.random.default_rng(0), confidence_source=_FixedSource(5.0, 3))
    with pytest.raises(ValueError, match="quality 1.5 outside"):
        Traversal("A", "m", 1.5, 1, (1.0,))
    with pytest.raises(ValueError, match="quality_beta"):
        SimulatorConfig(quality_beta=(0.0, 1.0))


class _GreedySource(SimulatedConfidence):
    """Draws far more numbers from its stream than the default source."""

    def image_confidences(self, traversal, rng):
        rng.normal(size=1000)
        return super().image_confidences(traversal, rng)


def test_geometry_has_its_own_stream():
    """Geometry and confidence source draw from rng.spawn(2): the source cannot move the geometry."""
    gt = straight_lanes()
    runs = [simulate_local_maps(gt, "A", 4, np.random.default_rng(3), images_per_map=5, confidence_source=src)
            for src in (None, _FixedSource(6.5), _GreedySource())]
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            assert a.traversal == b.traversal
            assert np.array_equal(a.local_map.points, b.local_map.points)
            assert np.array_equal(a.local_map.image_index, b.local_map.image_index)
            assert np.array_equal(a.pose_error, b.pose_error)
    assert [m.local_map.confidence for m in runs[1]] == [6.5] * 4
    # the geometry stream is the first child of the generator's seed sequence
    geometry = np.random.default_rng(3).spawn(2)[0]
    first = draw_traversals("A", 4, 5, geometry)[0]
    assert runs[0][0].traversal == first
