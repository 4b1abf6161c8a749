import numpy as np
import pytest

from cleanmap_train.fusion import LANE_MARKING_TYPES, ROAD_EDGE_TYPES, GeoFrame, MapError, read_lanelet2
from cleanmap_train.fusion.io_lanelet2 import scan_osm, way_ids

ALL_LINES = LANE_MARKING_TYPES + ROAD_EDGE_TYPES


def test_reads_the_karlsruhe_lane_markings(osm_path):
    raw = read_lanelet2(osm_path, merge=False)
    assert len(raw.lanes) == 187  # 102 line_thin + 85 line_thick ways
    assert raw.way_types["line_thin"] == 102 and raw.way_types["line_thick"] == 85
    assert raw.n_ways == 1140  # the file's 1141 ways less one marked action='delete'
    assert raw.load_errors == []
    merged = read_lanelet2(osm_path)
    assert len(merged.lanes) == 115
    total = sum(lane.length for lane in raw.lanes)
    assert total == pytest.approx(sum(lane.length for lane in merged.lanes), rel=1e-9)
    # 4144.3 m on the ground; the UTM grid (zone 32, 0.57 deg west of its meridian) scales by 0.99963
    assert total == pytest.approx(4144.3 * 0.99963, abs=0.5)
    assert {lane.type for lane in merged.lanes} == set(LANE_MARKING_TYPES)
    allp = np.concatenate([lane.points for lane in raw.lanes])
    assert 3000 < np.ptp(allp[:, 0]) < 3500 and np.ptp(allp[:, 1]) < 1000  # lon 8.4119-8.4588, ~3.4 km
    lane = merged.lanes[0]
    assert merged.ways[lane.id] == way_ids(lane.id) and len(merged.ways[lane.id]) >= 1
    assert "mapping_example.osm" in merged.name and "lat 49.0018 to 49.0111" in merged.name


def test_origin_projection_and_frame(osm_path):
    m = read_lanelet2(osm_path, origin=(49.0, 8.4))
    assert (m.frame.lat0, m.frame.lon0, m.frame.projection) == (49.0, 8.4, "utm")
    g = m.frame.to_geo(m.lanes[0].points[:1])[0]
    assert 49.0018 <= g[0] <= 49.0111 and 8.4119 <= g[1] <= 8.4588
    p = GeoFrame(49.0, 8.4, "local_cartesian")
    north, east = p.to_local(49.0 + 1e-4, 8.4)[0], p.to_local(49.0, 8.4 + 1e-4)[0]
    assert north[1] == pytest.approx(11.12, abs=0.01) and abs(north[0]) < 1e-6  # 1e-4 deg of latitude
    assert east[0] == pytest.approx(7.31, abs=0.01)  # shrinks with cos(latitude)
    back = p.to_geo(p.to_local([49.001, 49.002], [8.401, 8.403]))
    assert np.allclose(back[:, :2], [[49.001, 8.401], [49.002, 8.403]], atol=1e-10)


def test_road_edges_and_an_autoware_map(osm_path, kashiwa_path):
    m = read_lanelet2(osm_path, line_types=ALL_LINES, merge=False)
    assert len(m.lanes) == 187 + 238 + 325  # markings + road_border + curbstone ways
    k = read_lanelet2(kashiwa_path, merge=False)
    assert len(k.lanes) == 45 and k.way_types["line_thin"] == 45
    # the library skips the two Autoware regulatory elements it does not implement, and says so
    assert len(k.load_errors) == 4 and any("detection_area" in e for e in k.load_errors)
    assert scan_osm(kashiwa_path).max_id >= 10275
    with pytest.raises(MapError, match="no line strings of type curbstone .types present: .*line_thin"):
        read_lanelet2(kashiwa_path, line_types=("curbstone",))


def _write(tmp_path, body):
    p = tmp_path / "m.osm"
    p.write_text("<?xml version='1.0'?><osm version='0.6'>" + body + "</osm>")
    return p


def test_errors_name_the_file_and_element(tmp_path):
    with pytest.raises(MapError, match="no such Lanelet2 map file"):
        read_lanelet2(tmp_path / "missing.osm")
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm><node id='1'")
    with pytest.raises(MapError, match="bad.osm: not valid OSM XML"):
        read_lanelet2(bad)
    nodes = "<node id='1' lat='49.0' lon='8.4'/><node id='2' lat='49.0001' lon='8.4'/>"
    p = _write(tmp_path, nodes + "<way id='7'><nd ref='1'/><nd ref='9'/><tag k='type' v='line_thin'/></way>")
    with pytest.raises(MapError, match="way 7 references node 9"):
        read_lanelet2(p)
    p = _write(tmp_path, nodes + "<way id='7'><nd ref='1'/><tag k='type' v='line_thin'/></way>")
    with pytest.raises(MapError, match="way 7 .type line_thin. has 1 node"):
        read_lanelet2(p)
    p = _write(tmp_path, nodes + "<way id='7'><nd ref='1'/><nd ref='2'/><tag k='type' v='curbstone'/></way>")
    with pytest.raises(MapError, match="no line strings of type line_thin, line_thick .types present: curbstone"):
        read_lanelet2(p)
    p = _write(tmp_path, "<node id='1' lat='x' lon='8.4'/>")  # lanelet2 itself reads this as 0
    with pytest.raises(MapError, match="node 1 has no valid lat/lon"):
        read_lanelet2(p)
    with pytest.raises(MapError, match="root element is <foo>"):
        (tmp_path / "f.osm").write_text("<foo/>")
        read_lanelet2(tmp_path / "f.osm")
    with pytest.raises(MapError, match="the file has no nodes"):
        read_lanelet2(_write(tmp_path, ""))


def test_chains_join_and_elevation(tmp_path):
    body = ("<node id='1' lat='49.0' lon='8.4'><tag k='ele' v='110'/></node>"
            "<node id='2' lat='49.0001' lon='8.4'><tag k='ele' v='111'/></node>"
            "<node id='3' lat='49.0002' lon='8.4'><tag k='ele' v='112'/></node>"
            "<node id='4' lat='49.0002' lon='8.4001'/>"
            "<way id='10'><nd ref='2'/><nd ref='1'/><tag k='type' v='line_thin'/><tag k='subtype' v='dashed'/></way>"
            "<way id='11'><nd ref='2'/><nd ref='3'/><tag k='type' v='line_thin'/><tag k='subtype' v='solid'/></way>"
            "<way id='12'><nd ref='3'/><nd ref='4'/><tag k='type' v='line_thick'/></way>")
    m = read_lanelet2(_write(tmp_path, body), origin=(49.0, 8.4), projection="local_cartesian")
    assert sorted(lane.id for lane in m.lanes) == ["way:11+10", "way:12"] or \
        sorted(lane.id for lane in m.lanes) == ["way:10+11", "way:12"]
    lane = next(lane for lane in m.lanes if "+" in lane.id)
    assert lane.length == pytest.approx(22.24, abs=0.02)
    assert set(lane.subtype.split("|")) == {"dashed", "solid"} and np.allclose(sorted(lane.z), [110, 111, 112])
    assert next(lane for lane in m.lanes if lane.id == "way:12").z is None  # node 4 has no ele tag
    assert way_ids("way:11+10#1") == [11, 10] and way_ids("added:0") == []


def test_a_map_over_the_size_bound_is_refused_naming_its_size(tmp_path):
    """Reading takes about 50x the file (a 79 MB map peaked at 3.95 GB): a large one is refused unread."""
    from cleanmap_train.fusion.io_lanelet2 import MAX_MAP_BYTES, read_lanelet2, scan_osm
    from cleanmap_train.fusion.maps import MapError

    big = tmp_path / "big.osm"
    with big.open("wb") as f:
        f.truncate(MAX_MAP_BYTES + 2**20)  # sparse: 65 MiB on paper, nothing on disk
    with pytest.raises(MapError) as err:
        read_lanelet2(big)
    assert str(err.value) == (f"{big}: a Lanelet2 map of 65.0 MiB is larger than the 64 MiB read (reading it takes "
                              "about 50 times its size, 3.2 GB); split it into regions (e.g. osmium extract) and "
                              "fuse each")
    small = tmp_path / "small.osm"
    small.write_text("<osm></osm>" + " " * 100)
    with pytest.raises(MapError, match="a Lanelet2 map of 0.0 MiB is larger than the 0 MiB read"):
        scan_osm(small, max_bytes=10)
