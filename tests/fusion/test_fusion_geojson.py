import json

import numpy as np
import pytest
from fusion_helpers import straight_lanes

from cleanmap_train.fusion import LocalMap, MapError, read_lane_map, read_local_maps, write_lane_map
from cleanmap_train.fusion.io_geojson import local_maps_to_features


def test_lane_map_round_trip(tmp_path):
    lanes = straight_lanes()
    p = write_lane_map(tmp_path / "prior.geojson", lanes, properties={"L0": {"link_area": "A"}}, crs="EPSG:25832")
    back, areas = read_lane_map(p)
    assert [lane.id for lane in back] == ["L0", "L1", "L2", "L3"]
    assert np.allclose(back[2].points, lanes[2].points) and areas == {"L0": "A"}
    assert json.loads(p.read_text())["crs"]["properties"]["name"] == "EPSG:25832"


def test_local_maps_round_trip_and_grouping(tmp_path):
    m = LocalMap("m0", "A", [[0.0, 0.0], [1.0, 0.0], [2.0, 0.5]], [0, 1, 1], [8.0, 6.0], source_id="car7",
                 timestamps=[10.0, 10.5])
    feats = local_maps_to_features([m])
    feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[5, 5], [6, 5]]},
                  "properties": {"link_area": "A", "local_map_id": "m0", "image_index": [0, 1]}})
    feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [9, 9]},
                  "properties": {"link_area": "B", "local_map_id": "x", "confidence": 7.5}})
    p = tmp_path / "local.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    maps = {(lm.link_area, lm.id): lm for lm in read_local_maps(p)}
    a = maps[("A", "m0")]
    assert len(a.points) == 5 and a.image_index.tolist() == [0, 1, 1, 0, 1]
    assert a.confidence == 7.0 and a.source_id == "car7" and a.timestamps.tolist() == [10.0, 10.5]
    b = maps[("B", "x")]
    assert b.image_confidences.tolist() == [7.5] and b.points.tolist() == [[9.0, 9.0]]


def _collection(tmp_path, features, **extra):
    p = tmp_path / "f.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "features": features, **extra}))
    return p


def _feat(coords, kind="LineString", **props):
    return {"type": "Feature", "geometry": {"type": kind, "coordinates": coords}, "properties": props}


def test_errors_name_the_file_and_feature(tmp_path):
    with pytest.raises(MapError, match="no such GeoJSON file"):
        read_lane_map(tmp_path / "nope.geojson")
    bad = tmp_path / "bad.geojson"
    bad.write_text("{")
    with pytest.raises(MapError, match="bad.geojson: not valid JSON"):
        read_local_maps(bad)
    line = [[100.0, 200.0], [150.0, 200.0]]
    with pytest.raises(MapError, match="CRS EPSG:4326 is geographic"):
        read_lane_map(_collection(tmp_path, [_feat(line)], crs={"type": "name", "properties": {"name": "EPSG:4326"}}))
    with pytest.raises(MapError, match="look like lon/lat degrees"):
        read_lane_map(_collection(tmp_path, [_feat([[8.41, 49.01], [8.4101, 49.0102]])]))
    with pytest.raises(MapError, match="feature 1 has no 'local_map_id'"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m", confidence=5),
                                               _feat(line, link_area="A")]))
    with pytest.raises(MapError, match="local map m .link area A.: image 1 has confidence 12.0"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m",
                                                     image_confidences=[5, 12], image_index=[0, 1])]))
    with pytest.raises(MapError, match="feature 0: 3 image_index values for 2 vertices"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m",
                                                     image_confidences=[5, 6], image_index=[0, 1, 1])]))
    with pytest.raises(MapError, match="has neither 'confidence' nor 'image_confidences'"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m")]))
    with pytest.raises(MapError, match="feature 1: image_confidences differs"):
        read_local_maps(_collection(tmp_path, [_feat(line, link_area="A", local_map_id="m", confidence=5),
                                               _feat(line, link_area="A", local_map_id="m", confidence=6)]))
    with pytest.raises(MapError, match="feature 0 has geometry type 'Polygon'"):
        read_lane_map(_collection(tmp_path, [_feat([line], kind="Polygon")]))
    with pytest.raises(MapError, match="feature 0 vertex 1 is not finite"):
        p = tmp_path / "nan.geojson"
        p.write_text('{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, '
                     '"geometry": {"type": "LineString", "coordinates": [[0, 0], [NaN, 1]]}}]}')
        read_lane_map(p)
    with pytest.raises(MapError, match="no lane lines"):
        read_lane_map(_collection(tmp_path, []))
