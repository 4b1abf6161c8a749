import numpy as np
import pytest

from cleanmap_train.fusion import LANE_MARKING_TYPES, ROAD_EDGE_TYPES, MapError, read_lanelet2
from cleanmap_train.fusion.io_lanelet2 import LocalTangentPlane


def test_reads_the_karlsruhe_lane_markings(osm_path):
    raw = read_lanelet2(osm_path, merge_chains=False)
    assert len(raw.lanes) == 187  # 102 line_thin + 85 line_thick ways
    assert raw.way_types["line_thin"] == 102 and raw.way_types["line_thick"] == 85
    assert raw.n_ways == 1141
    merged = read_lanelet2(osm_path)
    assert len(merged.lanes) == 115
    total = sum(lane.length for lane in raw.lanes)
    assert total == pytest.approx(sum(lane.length for lane in merged.lanes), rel=1e-9)
    assert total == pytest.approx(4144.3, abs=0.5)
    assert {lane.type for lane in merged.lanes} == set(LANE_MARKING_TYPES)
    # the map spans lon 8.4119-8.4588 (~3.4 km) around its mean node
    allp = np.concatenate([lane.points for lane in raw.lanes])
    assert 3000 < np.ptp(allp[:, 0]) < 3500 and np.ptp(allp[:, 1]) < 1000


def test_road_edges_add_lines(osm_path):
    m = read_lanelet2(osm_path, line_types=LANE_MARKING_TYPES + ROAD_EDGE_TYPES, merge_chains=False)
    assert len(m.lanes) == 187 + 238 + 325  # markings + road_border + curbstone ways
    assert {"road_border", "curbstone"} <= {lane.type for lane in m.lanes}


def test_tangent_plane_scale():
    p = LocalTangentPlane(49.0, 8.4)
    assert np.allclose(p.to_enu(49.0, 8.4), 0.0, atol=1e-9)
    north = p.to_enu(49.0 + 1e-4, 8.4)
    east = p.to_enu(49.0, 8.4 + 1e-4)
    assert north[1] == pytest.approx(11.12, abs=0.01) and abs(north[0]) < 1e-6  # 1e-4 deg of latitude
    assert east[0] == pytest.approx(7.31, abs=0.01)  # shrinks with cos(latitude)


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
    p = _write(tmp_path, nodes + "<way id='7'><nd ref='1'/><nd ref='2'/><tag k='type' v='curbstone'/></way>")
    with pytest.raises(MapError, match="no ways of type line_thin, line_thick .types present: curbstone"):
        read_lanelet2(p)
    p = _write(tmp_path, "<node id='1' lat='x' lon='8.4'/>")
    with pytest.raises(MapError, match="node 1 has no valid lat/lon"):
        read_lanelet2(p)


def test_chains_join_and_elevation(tmp_path):
    body = ("<node id='1' lat='49.0' lon='8.4'><tag k='ele' v='110'/></node>"
            "<node id='2' lat='49.0001' lon='8.4'><tag k='ele' v='111'/></node>"
            "<node id='3' lat='49.0002' lon='8.4'><tag k='ele' v='112'/></node>"
            "<way id='a'><nd ref='2'/><nd ref='1'/><tag k='type' v='line_thin'/><tag k='subtype' v='dashed'/></way>"
            "<way id='b'><nd ref='2'/><nd ref='3'/><tag k='type' v='line_thin'/><tag k='subtype' v='solid'/></way>")
    m = read_lanelet2(_write(tmp_path, body), origin=(49.0, 8.4))
    assert len(m.lanes) == 1
    lane = m.lanes[0]
    assert lane.length == pytest.approx(22.24, abs=0.02)
    assert lane.subtype == "dashed|solid" and np.allclose(sorted(lane.z), [110, 111, 112])
