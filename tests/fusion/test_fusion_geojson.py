import json

import numpy as np
import pytest
from fusion_helpers import straight_lanes

from cleanmap_train.fusion import (
    GeoFrame,
    LocalMap,
    MapError,
    read_lane_map,
    read_local_maps,
    write_lane_map,
    write_local_maps,
)
from cleanmap_train.fusion.io_geojson import FRAME_MEMBER, local_maps_to_features

KARLSRUHE = GeoFrame(49.006, 8.426)


def test_geo_referenced_lanes_are_written_in_wgs84_lon_lat(tmp_path):
    lanes = straight_lanes()  # x in [-30, 30] m, y 0 .. 10.5 m about the origin
    p = write_lane_map(tmp_path / "prior.geojson", lanes, frame=KARLSRUHE, properties={"L0": {"link_area": "A"}})
    data = json.loads(p.read_text())
    assert FRAME_MEMBER not in data and "crs" not in data  # RFC 7946: WGS84 is implied
    lon, lat = np.array(data["features"][0]["geometry"]["coordinates"]).T
    assert np.allclose(lat, 49.006, atol=2e-4) and np.allclose(lon, 8.426, atol=5e-4)
    phi = np.radians(49.006)  # a degree of longitude on the WGS84 ellipsoid at this latitude, in metres
    deg = np.pi / 180 * 6378137.0 * np.cos(phi) / np.sqrt(1 - 0.00669438 * np.sin(phi) ** 2)
    assert np.ptp(lon) * deg == pytest.approx(60.0, rel=1e-3)
    back = read_lane_map(p, KARLSRUHE)
    assert [lane.id for lane in back.lanes] == ["L0", "L1", "L2", "L3"] and back.link_areas == {"L0": "A"}
    assert np.abs(back.lanes[2].points - lanes[2].points).max() < 0.002  # 8 decimals: about 1 mm
    other = GeoFrame(49.0, 8.4)  # read into another frame: the same place, other metres
    moved = read_lane_map(p, other).lanes[0].points
    assert np.abs(moved - lanes[0].points).max() > 100
    assert np.abs(other.convert_from(KARLSRUHE, lanes[0].points) - moved).max() < 0.002
    derived = read_lane_map(p)  # no frame given: one about the file's mean position
    assert derived.frame is not None and abs(derived.frame.lat0 - 49.006) < 1e-3


def test_local_metres_only_on_request_and_with_the_origin(tmp_path):
    lanes = straight_lanes()
    p = write_lane_map(tmp_path / "m.geojson", lanes, frame=KARLSRUHE, local_metres=True)
    data = json.loads(p.read_text())
    assert data[FRAME_MEMBER] == {"origin": [49.006, 8.426], "projection": "utm"}
    assert data["features"][1]["geometry"]["coordinates"][0] == [-30.0, 3.5]
    got = read_lane_map(p)
    assert got.frame == KARLSRUHE and np.allclose(got.lanes[1].points, lanes[1].points)
    unplaced = write_lane_map(tmp_path / "u.geojson", lanes)  # no frame: local metres, no place on Earth
    assert json.loads(unplaced.read_text())[FRAME_MEMBER] == {"origin": None}
    assert read_lane_map(unplaced).frame is None
    with pytest.raises(MapError, match="no place on Earth .* cannot be combined with a geo-referenced map"):
        read_lane_map(unplaced, KARLSRUHE)


def test_local_maps_round_trip_in_lon_lat_and_grouping(tmp_path):
    m = LocalMap("m0", "A", [[0.0, 0.0], [1.0, 0.0], [2.0, 0.5]], [0, 1, 1], [8.0, 6.0], source_id="car7",
                 timestamps=[10.0, 10.5])
    p = write_local_maps(tmp_path / "l.geojson", [m], frame=KARLSRUHE)
    back = read_local_maps(p, KARLSRUHE).local_maps[0]
    assert np.abs(back.points - m.points).max() < 0.002 and back.image_index.tolist() == [0, 1, 1]
    feats = local_maps_to_features([m])
    feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[5, 5], [6, 5]]},
                  "properties": {"link_area": "A", "local_map_id": "m0", "image_index": [0, 1]}})
    feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [9, 9]},
                  "properties": {"link_area": "B", "local_map_id": "x", "confidence": 7.5}})
    q = tmp_path / "local.geojson"
    q.write_text(json.dumps({"type": "FeatureCollection", FRAME_MEMBER: {"origin": None}, "features": feats}))
    maps = {(lm.link_area, lm.id): lm for lm in read_local_maps(q).local_maps}
    a = maps[("A", "m0")]
    assert len(a.points) == 5 and a.image_index.tolist() == [0, 1, 1, 0, 1]
    assert a.confidence == 7.0 and a.source_id == "car7" and a.timestamps.tolist() == [10.0, 10.5]
    assert maps[("B", "x")].image_confidences.tolist() == [7.5] and maps[("B", "x")].points.tolist() == [[9.0, 9.0]]


def _collection(tmp_path, features, **extra):
    p = tmp_path / "f.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "features": features, **extra}))
    return p


def _feat(coords, kind="LineString", **props):
    return {"type": "Feature", "geometry": {"type": kind, "coordinates": coords}, "properties": props}


def test_errors_name_the_file_and_feature(tmp_path):
    local = {FRAME_MEMBER: {"origin": None}}
    with pytest.raises(MapError, match="no such GeoJSON file"):
        read_lane_map(tmp_path / "nope.geojson")
    bad = tmp_path / "bad.geojson"
    bad.write_text("{")
    with pytest.raises(MapError, match="bad.geojson: not valid JSON"):
        read_local_maps(bad)
    line = [[100.0, 200.0], [150.0, 200.0]]
    with pytest.raises(MapError, match=r"coordinate \[100.0, 200.0\] is not WGS84 lon/lat .RFC 7946."):
        read_lane_map(_collection(tmp_path, [_feat(line)]))
    with pytest.raises(MapError, match="span 10 degrees, not a lane map"):
        read_lane_map(_collection(tmp_path, [_feat([[0.0, 0.0], [10.0, 3.0]])]))
    with pytest.raises(MapError, match="crs 'EPSG:25832' is a projected CRS"):
        read_lane_map(_collection(tmp_path, [_feat(line)], crs={"type": "name", "properties": {"name": "EPSG:25832"}}))
    with pytest.raises(MapError, match="cleanmap:frame: frame must be"):
        read_lane_map(_collection(tmp_path, [_feat(line)], **{FRAME_MEMBER: {"origin": [99, 8]}}))
    with pytest.raises(MapError, match="feature 1 has no 'local_map_id'"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m", confidence=5),
                                               _feat(line, link_area="A")], **local))
    with pytest.raises(MapError, match="local map m .link area A.: image 1 has confidence 12.0"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m",
                                                     image_confidences=[5, 12], image_index=[0, 1])], **local))
    with pytest.raises(MapError, match="feature 0: 3 image_index values for 2 vertices"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m",
                                                     image_confidences=[5, 6], image_index=[0, 1, 1])], **local))
    with pytest.raises(MapError, match="has neither 'confidence' nor 'image_confidences'"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m")], **local))
    with pytest.raises(MapError, match="feature 1: image_confidences differs"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m", confidence=5),
                                               _feat(line, link_area="A", local_map_id="m", confidence=6)], **local))
    with pytest.raises(MapError, match="feature 0 has geometry type 'Polygon'"):
        read_lane_map(_collection(tmp_path, [_feat([line], kind="Polygon")]))
    with pytest.raises(MapError, match="feature 0 vertex 1 is not finite"):
        p = tmp_path / "nan.geojson"
        p.write_text('{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, '
                     '"geometry": {"type": "LineString", "coordinates": [[0, 0], [NaN, 1]]}}]}')
        read_lane_map(p)
    with pytest.raises(MapError, match="no lane lines"):
        read_lane_map(_collection(tmp_path, []))


def test_a_local_map_split_across_two_link_areas_is_refused_naming_it(tmp_path):
    """One traversal in two link areas would be fused into both (its lanes counted twice)."""
    line = [[0.0, 0.0], [50.0, 0.0]]
    split = _collection(tmp_path, [_feat(line, link_area="A", local_map_id="m7", confidence=5),
                                   _feat(line, link_area="A", local_map_id="m8", confidence=5),
                                   _feat(line, link_area="B", local_map_id="m7", confidence=5)],
                        **{FRAME_MEMBER: {"origin": None}})
    with pytest.raises(MapError) as err:
        read_local_maps(split)
    assert str(err.value) == (f"{split}: feature 2: local map m7 is in link area B, but feature 0 put it in link "
                              "area A; a local map belongs to one link area (give each part its own local_map_id)")
