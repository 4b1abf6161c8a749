"""Hostile and broken Lanelet2 priors: non-finite or absurd coordinates are errors; a way with a
missing node (and the lanelet built on it) is reported on stdout and in the report and left out of
the updated map; the outputs are written atomically, the report last."""

import json
import xml.etree.ElementTree as ET

import pytest

from cleanmap_train.cli import main
from cleanmap_train.fusion import MapError, read_lane_map, read_lanelet2, write_local_maps
from cleanmap_train.fusion.lanelet2_update import write_lanelet2
from cleanmap_train.fusion.reproduce import build_link_areas


def _small_osm(*, drop_node=None, tag=None) -> str:
    """Three rows of 4 nodes: ways 100, 101 (line_thin) and 102 (virtual); lanelets 200 (100|101)
    and 201 (101|102). ``tag=(k, v)`` goes on node 2."""
    nodes, ways = [], []
    for row in range(3):
        ids = [1 + 4 * row + k for k in range(4)]
        for k, nid in enumerate(ids):
            extra = f"<tag k='{tag[0]}' v='{tag[1]}'/>" if tag and nid == 2 else ""
            if nid != drop_node:
                nodes.append(f"<node id='{nid}' lat='{49.0 + 0.0001 * k}' lon='{8.4 + 0.00003 * row}'>{extra}</node>")
        typ = "virtual" if row == 2 else "line_thin"
        ways.append(f"<way id='{100 + row}'>" + "".join(f"<nd ref='{i}'/>" for i in ids)
                    + f"<tag k='type' v='{typ}'/><tag k='subtype' v='solid'/></way>")
    rels = "".join(f"<relation id='{rid}'><member type='way' ref='{a}' role='left'/><member type='way' ref='{b}' "
                   "role='right'/><tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>"
                   for rid, a, b in ((200, 100, 101), (201, 101, 102)))
    return "<?xml version='1.0'?><osm version='0.6'>" + "".join(nodes) + "".join(ways) + rels + "</osm>"


@pytest.mark.parametrize("tag,reason", [
    (("ele", "nan"), "node 2 has ele='nan', not an elevation in -11000..9000 m"),
    (("ele", "1e308"), "node 2 has ele='1e308', not an elevation"),
    (("ele", "-inf"), "node 2 has ele='-inf', not an elevation"),
    (("local_x", "inf"), "node 2 has local_x='inf', not a coordinate"),
    (("y", "1e300"), "node 2 has y='1e300', not a coordinate"),
])
def test_non_finite_or_absurd_coordinates_are_errors(tmp_path, tag, reason):
    path = tmp_path / "m.osm"
    path.write_text(_small_osm(tag=tag))
    with pytest.raises(MapError) as err:
        read_lanelet2(path)
    assert str(err.value) == f"{path}: {reason}" or str(err.value).startswith(f"{path}: {reason}")


def test_a_geojson_vertex_with_a_non_finite_or_absurd_axis_is_an_error(tmp_path):
    for z, what in ((float("nan"), "is not finite"), (1e308, "is not a position")):
        path = tmp_path / "p.geojson"
        coords = [[8.4, 49.0, 100.0], [8.4001, 49.0, z]]
        path.write_text(json.dumps({"type": "FeatureCollection", "features": [
            {"type": "Feature", "properties": {"lane_id": "a"}, "geometry": {"type": "LineString",
                                                                            "coordinates": coords}}]}))
        with pytest.raises(MapError, match=f"feature 0 vertex 1 .*{what}"):
            read_lane_map(path)


def test_a_way_with_a_missing_node_is_reported_and_left_out(tmp_path):
    path = tmp_path / "m.osm"
    path.write_text(_small_osm(drop_node=10))
    prior = read_lanelet2(path)
    assert prior.dropped == [
        f"{path}: way 102 (type virtual) references node 10, which is not in the file; lanelet2 drops or empties "
        "it, so it is left out of the updated map",
        f"{path}: relation 201 (type lanelet) has member way 102, which is broken; lanelet2 drops or empties it, "
        "so it is left out of the updated map"]
    assert prior.dropped_ids == {("way", 102), ("relation", 201)}
    assert any("102" in e for e in prior.load_errors)  # lanelet2's own words, kept too
    report = write_lanelet2(tmp_path / "out.osm", prior)
    root = ET.parse(tmp_path / "out.osm").getroot()
    assert {int(w.get("id")) for w in root.iter("way")} == {100, 101}
    assert {int(r.get("id")) for r in root.iter("relation")} == {200}
    assert report.left_out == ["relation 201"] and report.to_json()["left_out"] == ["relation 201"]
    again = read_lanelet2(tmp_path / "out.osm")
    assert again.dropped == [] and again.load_errors == []
    ok = tmp_path / "ok.osm"
    ok.write_text(_small_osm())
    assert read_lanelet2(ok).dropped == []


@pytest.fixture(scope="module")
def broken_karlsruhe(osm_path, tmp_path_factory):
    """The Karlsruhe map with one node removed that only a virtual way uses; (path, way id, node id)."""
    tree = ET.parse(osm_path)
    root = tree.getroot()
    marking = {nd.get("ref") for w in root.iter("way")
               if any(t.get("k") == "type" and t.get("v") in ("line_thin", "line_thick") for t in w.iter("tag"))
               for nd in w.iter("nd")}
    for w in root.iter("way"):
        if any(t.get("k") == "type" and t.get("v") == "virtual" for t in w.iter("tag")):
            own = [nd.get("ref") for nd in w.iter("nd") if nd.get("ref") not in marking]
            if own:
                break
    node = next(n for n in root.iter("node") if n.get("id") == own[0])
    root.remove(node)
    path = tmp_path_factory.mktemp("broken") / "karlsruhe_broken.osm"
    tree.write(path, encoding="utf-8", xml_declaration=True)
    return path, int(w.get("id")), int(own[0])


def test_fusion_run_reports_the_dropped_way_and_leaves_it_out(osm_path, broken_karlsruhe, tmp_path, capsys):
    path, way, node = broken_karlsruhe
    prior = read_lanelet2(osm_path)
    (area, _), = build_link_areas(osm_path, seed=1, n_link_areas=1, images_per_map=6)
    local = write_local_maps(tmp_path / "local.geojson", area.local_maps, frame=prior.frame)
    out = tmp_path / "upd.geojson"
    (tmp_path / ".upd.osm.k1ll3d.tmp.osm").write_text("<osm>cut")  # what a killed run left
    assert main(["fusion", "run", "--prior", str(path), "--local-maps", str(local), "--policy", "baseline",
                 "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    want = f"note: {path}: way {way} (type virtual) references node {node}, which is not in the file"
    assert want in stdout and "broken elements of the prior left out" in stdout
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert any(f"way {way} (type virtual)" in d for d in report["prior_dropped"])
    assert any("relation " in d and f"way {way}" in d for d in report["prior_dropped"])
    assert report["prior_load_errors"]
    written = ET.parse(tmp_path / "upd.osm").getroot()
    assert way not in {int(w.get("id")) for w in written.iter("way")}
    assert read_lanelet2(tmp_path / "upd.osm").dropped == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.geojson", "upd.geojson", "upd.osm",
                                                          "upd.report.json"]  # no temporary left


@pytest.mark.slow
def test_a_run_killed_while_writing_the_osm_leaves_no_map_that_looks_complete(osm_path, tmp_path, capsys,
                                                                             monkeypatch):
    import cleanmap_train.fusion.lanelet2_update as upd

    prior = read_lanelet2(osm_path)
    (area, _), = build_link_areas(osm_path, seed=1, n_link_areas=1, images_per_map=6)
    local = write_local_maps(tmp_path / "local.geojson", area.local_maps, frame=prior.frame)

    def killed(path, *a, **k):  # the process dies inside the library's writer, half the file written
        with open(path, "w") as fh:
            fh.write("<osm><node")
        raise KeyboardInterrupt

    monkeypatch.setattr("lanelet2.io.writeRobust", killed)
    assert main(["fusion", "run", "--prior", str(osm_path), "--local-maps", str(local), "--policy", "baseline",
                 "--out", str(tmp_path / "upd.geojson")]) == 130  # Ctrl-C: one line, exit 130
    assert capsys.readouterr().err.splitlines()[-1] == ("cleanmap fusion: interrupted (Ctrl-C); the run did not "
                                                        "finish; run it again")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.geojson"]
    assert upd.write_lanelet2  # the module stays importable for the next run


def test_a_node_defined_twice_is_refused_naming_the_file_and_the_node(tmp_path, capsys):
    """lanelet2 keeps one of the two definitions silently: here the second lies 11 km north."""
    text = _small_osm().replace("</osm>", "<node id='2' lat='49.1' lon='8.4'/></osm>")
    path = tmp_path / "twice.osm"
    path.write_text(text)
    with pytest.raises(MapError) as err:
        read_lanelet2(path)
    assert str(err.value) == f"{path}: node 2 is defined twice; an OSM id names one node"
    out = tmp_path / "upd.geojson"
    assert main(["fusion", "run", "--prior", str(path), "--local-maps", str(tmp_path / "local.geojson"),
                 "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"cleanmap fusion: error: {path}: node 2 is defined twice; an OSM id names one node\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["twice.osm"]
    way = tmp_path / "way.osm"
    way.write_text(_small_osm().replace("</osm>", "<way id='100'><nd ref='1'/><nd ref='2'/></way></osm>"))
    with pytest.raises(MapError, match="way 100 is defined twice"):
        read_lanelet2(way)


def test_local_maps_with_lat_and_lon_swapped_are_one_line_exit_2(osm_path, tmp_path, capsys):
    """The UTM projector refuses a point far outside the prior's zone: a RuntimeError traceback before."""
    prior = read_lanelet2(osm_path)
    (area, _), = build_link_areas(osm_path, seed=1, n_link_areas=1, images_per_map=6)
    local = write_local_maps(tmp_path / "local.geojson", area.local_maps, frame=prior.frame)
    data = json.loads(local.read_text())
    for f in data["features"]:  # [lat, lon] written where RFC 7946 wants [lon, lat]
        f["geometry"]["coordinates"] = [[c[1], c[0], *c[2:]] for c in f["geometry"]["coordinates"]]
    local.write_text(json.dumps(data))
    out = tmp_path / "upd.geojson"
    assert main(["fusion", "run", "--prior", str(osm_path), "--local-maps", str(local), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cleanmap fusion: error: {local}: a point lies too far from the map's frame (utm metres "
                          f"about lat {prior.frame.lat0:.6f}, lon {prior.frame.lon0:.6f}) to project: Latitude ")
    assert err.endswith("out of legal range for UTM zone 32; are longitude and latitude swapped (RFC 7946 is "
                        "[lon, lat]), or is the file of another place?\n") and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.geojson"]
