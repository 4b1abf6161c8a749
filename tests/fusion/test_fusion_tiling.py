import pytest

from cleanmap_train.fusion import (
    LANE_MARKING_TYPES,
    ROAD_EDGE_TYPES,
    LaneLine,
    pick_link_areas,
    read_lanelet2,
    tile_lanes,
)
from cleanmap_train.fusion.tiling import direction_stats, min_line_gap


def test_tiles_clip_lanes_and_keep_length():
    lane = LaneLine("a", [[0.0, 1.0], [95.0, 1.0]])
    tiles = tile_lanes([lane], 40.0, origin=(0.0, 0.0))
    assert [t.id for t in tiles] == ["t0_0", "t1_0", "t2_0"]
    assert [round(t.lane_length, 6) for t in tiles] == [40.0, 40.0, 15.0]
    assert tiles[1].bounds == (40.0, 0.0, 80.0, 40.0)


def test_direction_and_gap():
    lanes = [LaneLine("a", [[0, 0], [50, 0]]), LaneLine("b", [[0, 3], [50, 3.5]]), LaneLine("c", [[10, -5], [10, 5]])]
    d, share = direction_stats(lanes)
    assert abs(d[0]) > 0.99 and share == pytest.approx(100.0025 / 110.0025)  # the 10 m cross line is off
    assert min_line_gap(lanes[:2]) == 3.0 and min_line_gap(lanes) == 0.0


def test_picks_multi_lane_road_segments_from_karlsruhe(osm_path):
    m = read_lanelet2(osm_path, line_types=LANE_MARKING_TYPES + ROAD_EDGE_TYPES)
    tiles = tile_lanes(m.lanes, 50.0)
    picked = pick_link_areas(tiles, 6)
    assert len(picked) == 6
    for t in picked:
        long_lines = [lane for lane in t.lanes if lane.length >= 25.0]
        assert len(long_lines) >= 4 and direction_stats(t.lanes)[1] >= 0.8 and min_line_gap(t.lanes) >= 2.0
    only_markings = pick_link_areas(tile_lanes(read_lanelet2(osm_path).lanes, 50.0), 6)
    assert len(only_markings) < 6  # why the road edges are included
