"""Link areas of a fusion job (fusion.partition) and the whole-map fusion (fusion.map_fusion):
prior lanes by box and margin, one link area per prior lane, the prior's own link areas, an area
without points skipped, and a failing area recorded while the others are kept."""

import numpy as np
import pytest
from fusion_helpers import straight_lanes

from cleanmap_train.fusion import LocalMap, fuse_map, parse_policy, partition_link_areas
from cleanmap_train.fusion import map_fusion as map_fusion_module
from cleanmap_train.fusion.map_fusion import FAILED, NOT_IN_A_LINK_AREA


def local(mid, area, y_values, x=(-20.0, 20.0), conf=8.0):
    xs = np.linspace(x[0], x[1], 41)
    pts = np.concatenate([np.column_stack([xs, np.full(len(xs), y)]) for y in y_values]) if y_values else np.zeros((0, 2))
    return LocalMap(mid, area, pts, np.zeros(len(pts), dtype=np.int64), [conf])


@pytest.fixture
def prior():
    # two roads 50 m apart (y 0 / 3.5 and 50 / 53.5) and a line at y 26 between them
    return straight_lanes(offsets=(0.0, 3.5, 50.0, 53.5, 26.0))


def test_prior_lanes_by_box_and_margin(prior):
    maps = [local("a1", "A", [0.0, 3.5]), local("b1", "B", [50.0, 53.5]), local("a2", "A", [0.1, 3.6])]
    part = partition_link_areas(prior, maps, margin=5.0)
    assert [a.id for a in part.areas] == ["A", "B"]
    assert [[lane.id for lane in a.prior] for a in part.areas] == [["L0", "L1"], ["L2", "L3"]]
    assert [[m.id for m in a.local_maps] for a in part.areas] == [["a1", "a2"], ["b1"]]
    assert part.claimed == {"L0": "A", "L1": "A", "L2": "B", "L3": "B"} and part.notes == [] and part.skipped == {}
    assert [lane.id for lane in part.unclaimed(prior)] == ["L4"]
    assert all(a.ground_truth is None for a in part.areas)


def test_a_lane_near_two_areas_goes_to_the_first_with_a_note(prior):
    maps = [local("a1", "A", [0.0, 3.5]), local("b1", "B", [50.0, 53.5])]
    part = partition_link_areas(prior, maps, margin=25.0, ground_truth=prior)
    assert [[lane.id for lane in a.prior] for a in part.areas] == [["L0", "L1", "L4"], ["L2", "L3"]]
    assert part.notes == ["prior lane L4 lies in link areas A and B; the update of A is kept"]
    # ground truth is only measured against: every area gets each lane it comes near
    assert [[lane.id for lane in a.ground_truth] for a in part.areas] == [["L0", "L1", "L4"], ["L2", "L3", "L4"]]


def test_the_priors_own_link_areas_and_an_area_without_points(prior):
    maps = [local("a1", "A", [0.0, 3.5]), local("c1", "C", []), local("c2", "C", [])]
    part = partition_link_areas(prior, maps, prior_area={"L0": "B"}, margin=5.0)
    assert [(a.id, [lane.id for lane in a.prior]) for a in part.areas] == [("A", ["L1"])]
    assert part.skipped == {"C": "its 2 local map(s) hold no points"}
    with pytest.raises(ValueError, match="margin must be >= 0 m, got -1"):
        partition_link_areas(prior, maps, margin=-1)


def test_fuse_map_keeps_the_others_when_an_area_fails(prior, monkeypatch):
    # three traversals per area: A sees its second line 1 m off the prior's, B sees its road as it is
    maps = [local(f"{area.lower()}{i}", area, [y + d for y in ys], x=(-30.0, 30.0))
            for area, ys in (("A", (0.0, 4.5)), ("B", (50.0, 53.5))) for i, d in enumerate((0.0, 0.05, -0.05))]
    maps.append(local("c1", "C", []))
    real = map_fusion_module.fuse_link_area

    def fails_on_b(area, policy, config):
        if area.id == "B":
            raise ValueError("link area B: broken geometry")
        return real(area, policy, config)

    good = fuse_map(prior, maps, parse_policy("baseline"), margin=5.0)
    monkeypatch.setattr(map_fusion_module, "fuse_link_area", fails_on_b)
    out = fuse_map(prior, maps, parse_policy("baseline"), margin=5.0)
    assert out.n_link_areas == 3 and out.n_failed == 2
    assert out.failures == [{"link_area": "C", "error": "MapError: its 1 local map(s) hold no points"},
                            {"link_area": "B", "error": "ValueError: link area B: broken geometry"}]
    assert list(out.results) == ["A"] and list(good.results) == ["A", "B"]
    assert out.results["A"].to_json() == good.results["A"].to_json()
    # B keeps its prior lanes, marked failed; L4 lies in no link area
    assert {k: v["status"] for k, v in out.properties.items() if k in ("L2", "L3", "L4")} == \
        {"L2": FAILED, "L3": FAILED, "L4": NOT_IN_A_LINK_AREA}
    assert [lane.id for lane in out.lanes][-3:] == ["L2", "L3", "L4"]
    assert all(np.array_equal(a.points, b.points) for a, b in zip(out.lanes[-3:], prior[2:], strict=True))
    assert [(c.kind, c.lane_id) for c in out.changes] == [(c.kind, c.lane_id) for c in good.changes] \
        == [("shift", "L0"), ("shift", "L1")]
    assert {k: v["status"] for k, v in good.properties.items()} == {
        "L0": "shifted", "L1": "shifted", "L2": "unchanged", "L3": "unchanged", "L4": NOT_IN_A_LINK_AREA}


def test_a_traversal_copied_into_a_renamed_link_area_gets_a_note_naming_both(prior):
    a1 = local("a1", "A", [0.0, 3.5])
    copy = LocalMap("a1-copy", "A-renamed", a1.points.copy(), a1.image_index.copy(), [8.0])
    part = partition_link_areas(prior, [a1, local("a2", "A", [0.1, 3.6]), copy], margin=5.0)
    assert part.notes[0] == ("local map a1-copy (link area A-renamed) has the points of local map a1 (link area A): "
                             "one traversal in two link areas is fused into both and its lanes count twice; give "
                             "each traversal once")
    assert partition_link_areas(prior, [a1, local("a2", "A", [0.1, 3.6])], margin=5.0).notes == []
