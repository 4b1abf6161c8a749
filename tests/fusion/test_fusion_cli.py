import json

import numpy as np
import pytest

from cleanmap_train.cli import main
from cleanmap_train.fusion import LaneLine, read_lane_map, read_lanelet2, write_lane_map, write_local_maps
from cleanmap_train.fusion.io_geojson import FRAME_MEMBER
from cleanmap_train.fusion.reproduce import build_link_areas

pytestmark = pytest.mark.slow


def test_reproduce_command_with_seeds(kashiwa_path, tmp_path, capsys):
    rc = main(["fusion", "reproduce", "--map", str(kashiwa_path), "--out", str(tmp_path / "f"), "--link-areas", "1",
               "--maps-per-area", "3", "--images-per-map", "6", "--no-plots", "--seeds", "2"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "from lanelet2_map.osm (Lanelet2, lat 35.9029" in out and "2 seed(s) x 1 link areas" in out
    assert "paper (their data) mean AME: baseline=0.37" in out and "map_threshold" in out
    t = json.loads((tmp_path / "f" / "table.json").read_text())
    assert t["maps_per_area"] == 3 and len(t["rows"]) == 2 and not (tmp_path / "f" / "ame.png").exists()


def test_reproduce_usage_errors(tmp_path, capsys):
    assert main(["fusion", "reproduce", "--map", str(tmp_path / "none.osm"), "--out", str(tmp_path / "o")]) == 2
    assert "no such Lanelet2 map file" in capsys.readouterr().err
    assert main(["fusion", "reproduce", "--map", "x.osm", "--out", str(tmp_path / "o"), "--set", "tile_lenght=3"]) == 2
    assert "tile_lenght: unknown key" in capsys.readouterr().err
    assert main(["fusion", "reproduce", "--map", "x.osm", "--out", str(tmp_path / "o"), "--seeds", "0"]) == 2
    assert "--seeds must be >= 1" in capsys.readouterr().err


def test_run_command_on_geojson_in_local_metres(osm_path, tmp_path, capsys):
    (area, _), = build_link_areas(osm_path, seed=0, n_link_areas=1, images_per_map=6)
    prior = write_lane_map(tmp_path / "prior.geojson", area.prior)  # no frame: local metres, no place
    gt = write_lane_map(tmp_path / "gt.geojson", area.ground_truth)
    local = write_local_maps(tmp_path / "local.geojson", area.local_maps)
    out = tmp_path / "updated.geojson"
    rc = main(["fusion", "run", "--prior", str(prior), "--local-maps", str(local), "--policy", "seq3",
               "--out", str(out), "--ground-truth", str(gt)])
    assert rc == 0
    text = capsys.readouterr().out
    assert f"link area {area.id}: 3/5 local maps selected" in text and "AME" in text and "local metres" in text
    back = read_lane_map(out)
    assert set(back.link_areas.values()) == {area.id} and len(back.lanes) > 0 and back.frame is None
    report = json.loads(out.with_suffix(".report.json").read_text())
    r = report["link_areas"][area.id]
    assert r["policy"] == "seq3" and len(r["selected"]) == 3 and r["metrics"]["ame"] >= 0
    feats = json.loads(out.read_text())["features"]
    assert {f["properties"]["status"] for f in feats} <= {"unchanged", "shifted", "added", "unobserved"}
    assert main(["fusion", "run", "--prior", str(prior), "--local-maps", str(local), "--policy", "seq9",
                 "--out", str(out), "--overwrite"]) == 2
    assert "unknown policy 'seq9'" in capsys.readouterr().err
    assert main(["fusion", "run", "--prior", str(prior), "--local-maps", str(local), "--out", str(out),
                 "--overwrite", "--out-osm", str(tmp_path / "x.osm")]) == 2
    assert "--out-osm needs a Lanelet2 .osm prior" in capsys.readouterr().err


def test_run_on_a_lanelet2_prior_writes_lanelet2_and_wgs84(kashiwa_path, tmp_path, capsys):
    prior = read_lanelet2(kashiwa_path)
    (area, _), = build_link_areas(kashiwa_path, seed=1, n_link_areas=1, images_per_map=6)
    local = write_local_maps(tmp_path / "local.geojson", area.local_maps, frame=prior.frame)  # lon/lat
    out = tmp_path / "updated.geojson"
    rc = main(["fusion", "run", "--prior", str(kashiwa_path), "--local-maps", str(local), "--policy", "baseline",
               "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "WGS84 lon/lat" in text and "updated.osm (Lanelet2:" in text
    data = json.loads(out.read_text())
    assert FRAME_MEMBER not in data
    coords = np.concatenate([np.array(f["geometry"]["coordinates"]) for f in data["features"]])
    # at the prior's place on Earth: Kashiwa, lat 35.9029-35.9042, lon 139.9328-139.9346
    assert coords[:, 1].min() > 35.902 and coords[:, 1].max() < 35.905
    assert coords[:, 0].min() > 139.932 and coords[:, 0].max() < 139.935
    report = json.loads(out.with_suffix(".report.json").read_text())
    upd = read_lanelet2(tmp_path / "updated.osm", origin=(prior.frame.lat0, prior.frame.lon0))
    detected = report["link_areas"][area.id]["detected_changes"]
    assert detected and report["lanelet2"]["restored_elements"] == 3  # MetaInfo + 2 Autoware regulatory elements
    ids = {lane.id for lane in upd.lanes}
    for c in detected:
        if c["kind"] == "delete":
            assert c["lane_id"] not in ids
        elif c["kind"] == "shift":
            moved = next(lane for lane in upd.lanes if lane.id == c["lane_id"])
            orig = next(lane for lane in prior.lanes if lane.id == c["lane_id"])
            assert np.abs(moved.points - orig.points - c["offset"]).max() < 0.01
    assert len(report["lanelet2"]["added_ways"]) == sum(c["kind"] == "add" for c in detected)


def test_run_records_a_failing_link_area_and_keeps_the_others(osm_path, tmp_path, capsys, monkeypatch):
    from cleanmap_train.fusion import map_fusion

    areas = [a for a, _ in build_link_areas(osm_path, seed=2, n_link_areas=2, images_per_map=4)]
    for a in areas:  # lane ids unique across the two areas, each lane in its own link area
        a.prior = [LaneLine(f"{a.id}/{lane.id}", lane.points, lane.type) for lane in a.prior]
    prior = write_lane_map(tmp_path / "prior.geojson", [lane for a in areas for lane in a.prior],
                           properties={lane.id: {"link_area": a.id} for a in areas for lane in a.prior})
    local = write_local_maps(tmp_path / "local.geojson", [m for a in areas for m in a.local_maps])
    args = ["fusion", "run", "--prior", str(prior), "--local-maps", str(local), "--policy", "seq3"]
    assert main(args + ["--out", str(tmp_path / "all.geojson")]) == 0
    capsys.readouterr()
    real, bad = map_fusion.fuse_link_area, areas[1].id

    def fails(area, policy, config):
        if area.id == bad:
            raise ValueError(f"link area {area.id}: bad geometry")
        return real(area, policy, config)

    monkeypatch.setattr(map_fusion, "fuse_link_area", fails)
    out = tmp_path / "one_failed.geojson"
    assert main(args + ["--out", str(out)]) == 1  # exit 1: a link area failed
    err = capsys.readouterr().err
    assert f"1 of 2 link area(s) failed (errors in {out.with_suffix('.report.json')})" in err
    assert f"link area {bad}: ValueError: link area {bad}: bad geometry" in err
    report = json.loads(out.with_suffix(".report.json").read_text())
    full = json.loads((tmp_path / "all.report.json").read_text())
    assert report["n_link_areas"] == 2 and report["n_failed"] == 1 and report["engine"] == {"engine": "serial"}
    assert report["failures"] == [{"link_area": bad, "error": f"ValueError: link area {bad}: bad geometry"}]
    assert list(report["link_areas"]) == [areas[0].id]
    assert report["link_areas"][areas[0].id] == full["link_areas"][areas[0].id]
    status = {f["properties"]["lane_id"]: f["properties"]["status"] for f in json.loads(out.read_text())["features"]}
    assert {status[lane.id] for lane in areas[1].prior} == {"failed"}  # its prior lanes kept as they were


def test_engine_flag_errors(tmp_path, capsys):
    base = ["fusion", "run", "--prior", "p.geojson", "--local-maps", "l.geojson", "--out", str(tmp_path / "o.geojson")]
    assert main(base + ["--ray-address", "auto"]) == 2
    assert "--ray-address and --num-cpus need --engine ray" in capsys.readouterr().err
    assert main(base + ["--engine", "ray", "--ray-address", "auto", "--num-cpus", "2"]) == 2
    assert "a cluster at --ray-address has its own" in capsys.readouterr().err
    assert main(["fusion", "reproduce", "--map", "x.osm", "--out", str(tmp_path / "r"), "--engine", "ray",
                 "--num-cpus", "0"]) == 2
    assert "--num-cpus must be >= 1, got 0" in capsys.readouterr().err
