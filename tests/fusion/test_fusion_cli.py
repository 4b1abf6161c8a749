import json

import pytest

from cleanmap_train.cli import main
from cleanmap_train.fusion import read_lane_map, write_lane_map
from cleanmap_train.fusion.io_geojson import local_maps_to_features
from cleanmap_train.fusion.reproduce import build_link_areas

pytestmark = pytest.mark.slow


def test_reproduce_command(osm_path, tmp_path, capsys):
    rc = main(["fusion", "reproduce", "--map", str(osm_path), "--out", str(tmp_path / "f"), "--link-areas", "1",
               "--maps-per-area", "3", "--images-per-map", "6", "--no-plots", "--set", "tile_length=50"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "mean AME (m):" in out and "paper (their data) mean AME: baseline=0.37" in out
    t = json.loads((tmp_path / "f" / "table.json").read_text())
    assert t["maps_per_area"] == 3 and len(t["rows"]) == 1 and not (tmp_path / "f" / "ame.png").exists()


def test_reproduce_usage_errors(tmp_path, capsys):
    assert main(["fusion", "reproduce", "--map", str(tmp_path / "none.osm"), "--out", str(tmp_path)]) == 2
    assert "no such Lanelet2 map file" in capsys.readouterr().err
    assert main(["fusion", "reproduce", "--map", "x.osm", "--out", str(tmp_path), "--set", "tile_lenght=3"]) == 2
    assert "tile_lenght: unknown key" in capsys.readouterr().err


def test_run_command_on_geojson(osm_path, tmp_path, capsys):
    (area, _), = build_link_areas(osm_path, seed=0, n_link_areas=1, images_per_map=6)
    prior = write_lane_map(tmp_path / "prior.geojson", area.prior)
    gt = write_lane_map(tmp_path / "gt.geojson", area.ground_truth)
    local = tmp_path / "local.geojson"
    local.write_text(json.dumps({"type": "FeatureCollection", "features": local_maps_to_features(area.local_maps)}))
    out = tmp_path / "updated.geojson"
    rc = main(["fusion", "run", "--prior", str(prior), "--local-maps", str(local), "--policy", "seq3",
               "--out", str(out), "--ground-truth", str(gt)])
    assert rc == 0
    text = capsys.readouterr().out
    assert f"link area {area.id}: 3/5 local maps selected" in text and "AME" in text
    lanes, areas = read_lane_map(out)
    assert set(areas.values()) == {area.id} and len(lanes) > 0
    report = json.loads(out.with_suffix(".report.json").read_text())
    r = report["link_areas"][area.id]
    assert r["policy"] == "seq3" and len(r["selected"]) == 3 and r["metrics"]["ame"] >= 0
    feats = json.loads(out.read_text())["features"]
    assert {f["properties"]["status"] for f in feats} <= {"unchanged", "shifted", "added", "unobserved"}
    assert main(["fusion", "run", "--prior", str(prior), "--local-maps", str(local), "--policy", "seq9",
                 "--out", str(out)]) == 2
    assert "unknown policy 'seq9'" in capsys.readouterr().err


def test_run_command_with_a_lanelet2_prior(osm_path, tmp_path, capsys):
    (area, _), = build_link_areas(osm_path, seed=1, n_link_areas=1, images_per_map=6)
    local = tmp_path / "local.geojson"
    local.write_text(json.dumps({"type": "FeatureCollection", "features": local_maps_to_features(area.local_maps)}))
    out = tmp_path / "updated.geojson"
    rc = main(["fusion", "run", "--prior", str(osm_path), "--line-types", "line_thin,line_thick,road_border,curbstone",
               "--local-maps", str(local), "--policy", "band", "--out", str(out)])
    assert rc == 0
    feats = json.loads(out.read_text())["features"]
    statuses = [f["properties"]["status"] for f in feats]
    assert statuses.count("not in a link area") > 300  # the rest of the Karlsruhe map passes through
    assert any(f["properties"].get("link_area") == area.id for f in feats)
    assert "local maps selected" in capsys.readouterr().out
