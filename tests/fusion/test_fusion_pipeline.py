import math

import numpy as np
import pytest
from fusion_helpers import straight_lanes

from cleanmap_train.fusion import POLICIES, FusionConfig, LinkArea, LocalMap, MapError, fuse_link_area


def _local(mid, pts, conf=8.0):
    pts = np.asarray(pts, dtype=float).reshape(-1, 2)
    return LocalMap(mid, "A", pts, np.zeros(len(pts), dtype=int), [conf])


def test_no_local_maps_keeps_the_prior():
    gt = straight_lanes()
    r = fuse_link_area(LinkArea("A", gt, [], gt), POLICIES["seq3"])
    assert r.selected == [] and r.fused_lanes == [] and r.update.changes == []
    assert [lane.id for lane in r.update.lanes] == [lane.id for lane in gt]
    assert math.isnan(r.metrics["ame"]) and r.metrics["coverage"] == 0.0
    assert r.metrics_updated["ame"] == pytest.approx(0.0, abs=1e-12)
    assert "kept no local map" in r.notes[0]


def test_empty_single_point_and_all_noise_local_maps():
    gt = straight_lanes()
    rng = np.random.default_rng(0)
    maps = [_local("empty", np.zeros((0, 2)), 9.0), _local("one", [[0.0, 0.0]], 8.5),
            _local("noise", rng.uniform(-30, 30, (40, 2)) + [0, 60], 8.0)]  # > 19 m from every lane
    r = fuse_link_area(LinkArea("A", gt, maps, gt), POLICIES["baseline"])
    assert r.selected == ["empty", "one", "noise"]
    assert any("empty: 0 point(s), not aligned" in n for n in r.notes)
    assert any("one: 1 point(s), not aligned" in n for n in r.notes)
    assert any("noise: ICP fitness 0.00" in n for n in r.notes)
    assert r.fused_lanes == [] and math.isnan(r.metrics["ame"])
    assert r.update.status == {lane.id: "unobserved" for lane in gt}  # nothing near them was seen


def test_empty_prior_and_threshold_that_removes_everything():
    gt = straight_lanes()
    pts = np.concatenate([lane.sample(0.5) for lane in gt])
    maps = [_local(f"m{k}", pts + 0.02 * k, 6.0) for k in range(2)]
    r = fuse_link_area(LinkArea("A", [], maps, gt), POLICIES["baseline"])
    assert "prior map is empty: local maps not aligned" in r.notes
    assert len(r.fused_lanes) == len(gt) and all(c.kind == "add" for c in r.update.changes)
    assert r.metrics["ame"] < 0.05
    t = fuse_link_area(LinkArea("A", gt, maps, gt), POLICIES["threshold"])  # every image < 7
    assert t.selected == [] and t.fused_lanes == []


def test_link_area_validation():
    gt = straight_lanes()
    with pytest.raises(MapError, match="local map id 'm' appears more than once"):
        LinkArea("A", gt, [_local("m", [[0, 0]]), _local("m", [[1, 1]])])
    with pytest.raises(MapError, match="local map m belongs to link area A"):
        LinkArea("B", gt, [_local("m", [[0, 0]])])
    with pytest.raises(ValueError, match="trim_fraction"):
        FusionConfig(icp=type(FusionConfig().icp)(trim_fraction=0.0))
