"""``cleanmap fusion run`` checks every file it writes before it reads anything: an output that is
an input is refused, so is one that exists unless ``--overwrite``, and ``--overwrite`` deletes all of
the earlier run's outputs first, so a run that stops half-way never leaves its files beside the old ones."""

from __future__ import annotations

import json

import pytest

from cleanmap_train.cli import main
from cleanmap_train.fusion import read_lanelet2, write_local_maps
from cleanmap_train.fusion.reproduce import build_link_areas

OSM = "<?xml version='1.0'?><osm version='0.6'><node id='1' lat='49.0' lon='8.4'/></osm>"


@pytest.fixture
def inputs(tmp_path):
    """A prior ``P.osm`` and a local-maps file: never read, the checks come first."""
    prior, local = tmp_path / "P.osm", tmp_path / "local.geojson"
    prior.write_text(OSM)
    local.write_text('{"type": "FeatureCollection", "features": []}')
    return prior, local


def _run(prior, local, *extra) -> list[str]:
    return ["fusion", "run", "--prior", str(prior), "--local-maps", str(local), *extra]


def test_the_default_osm_output_on_the_prior_is_refused(inputs, tmp_path, capsys):
    prior, local = inputs
    assert main(_run(prior, local, "--out", str(tmp_path / "P.geojson"), "--overwrite")) == 2
    assert capsys.readouterr().err == (
        f"cleanmap fusion: error: --out-osm {prior} (the default: --out with .osm) is the --prior input {prior}; "
        "writing it would destroy that input: give another --out-osm\n")
    assert prior.read_text() == OSM
    assert sorted(p.name for p in tmp_path.iterdir()) == ["P.osm", "local.geojson"]


def test_a_report_on_the_local_maps_or_an_output_on_a_link_to_an_input_is_refused(inputs, tmp_path, capsys):
    prior, local = inputs
    before = local.read_text()
    assert main(_run(prior, local, "--out", str(tmp_path / "u.geojson"), "--report", str(local), "--overwrite")) == 2
    assert (f"error: --report {local} is the --local-maps input {local}; writing it would destroy that input: "
            "give another --report\n") in capsys.readouterr().err
    link = tmp_path / "link.osm"
    link.symlink_to(prior)
    assert main(_run(prior, local, "--out", str(tmp_path / "u.geojson"), "--out-osm", str(link))) == 2
    assert f"error: --out-osm {link} is the --prior input {prior}" in capsys.readouterr().err
    assert main(_run(prior, local, "--out", str(tmp_path / "u.geojson"), "--report",
                     str(tmp_path / "u.geojson"))) == 2
    assert f"--report {tmp_path / 'u.geojson'} is also --out {tmp_path / 'u.geojson'}" in capsys.readouterr().err
    assert local.read_text() == before and prior.read_text() == OSM
    assert sorted(p.name for p in tmp_path.iterdir()) == ["P.osm", "link.osm", "local.geojson"]


def test_an_existing_out_osm_or_report_is_refused_without_overwrite(inputs, tmp_path, capsys):
    prior, local = inputs
    osm, report = tmp_path / "kept.osm", tmp_path / "kept.json"
    osm.write_text("<osm/>")
    assert main(_run(prior, local, "--out", str(tmp_path / "u.geojson"), "--out-osm", str(osm))) == 2
    assert capsys.readouterr().err == (f"cleanmap fusion: error: --out-osm {osm} already holds kept.osm; give "
                                       "--overwrite to replace it, or another --out-osm\n")
    report.write_text("{}")
    assert main(_run(prior, local, "--out", str(tmp_path / "u.geojson"), "--report", str(report))) == 2
    assert f"--report {report} already holds kept.json" in capsys.readouterr().err
    default = tmp_path / "u.report.json"
    default.write_text("{}")
    assert main(_run(prior, local, "--out", str(tmp_path / "u.geojson"), "--out-osm", str(tmp_path / "n.osm"))) == 2
    assert f"--report {default} (the default: --out with .report.json) already holds" in capsys.readouterr().err
    assert osm.read_text() == "<osm/>" and report.read_text() == "{}" and default.read_text() == "{}"
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "keep.txt").write_text("x")
    assert main(_run(prior, local, "--out", str(tmp_path / "u.geojson"), "--report", str(folder), "--overwrite")) == 2
    assert f"--report {folder} is a folder; it names a file to write" in capsys.readouterr().err
    assert (folder / "keep.txt").read_text() == "x"


def test_a_run_killed_after_overwrite_leaves_none_of_the_earlier_runs_files(osm_path, tmp_path, capsys, monkeypatch):
    prior = read_lanelet2(osm_path)
    (area, _), = build_link_areas(osm_path, seed=1, n_link_areas=1, images_per_map=6)
    local = write_local_maps(tmp_path / "local.geojson", area.local_maps, frame=prior.frame)
    out = tmp_path / "upd.geojson"
    for name in ("upd.geojson", "upd.osm", "upd.report.json"):  # what the earlier run wrote
        (tmp_path / name).write_text("earlier")

    def killed(*a, **k):  # the process dies after the new .osm, before the GeoJSON
        raise KeyboardInterrupt

    monkeypatch.setattr("cleanmap_train.fusion.io_geojson.write_lane_map", killed)
    assert main(["fusion", "run", "--prior", str(osm_path), "--local-maps", str(local), "--policy", "baseline",
                 "--out", str(out), "--overwrite"]) == 130  # Ctrl-C: one line naming what was kept
    assert capsys.readouterr().err.splitlines()[-1] == ("cleanmap fusion: interrupted (Ctrl-C); kept upd.osm and no "
                                                        "report: the run did not finish; rerun with --overwrite")
    # the new map without a report: the run did not finish, and no earlier report sits beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.geojson", "upd.osm"]
    assert (tmp_path / "upd.osm").read_text() != "earlier"
    monkeypatch.undo()
    capsys.readouterr()
    assert main(["fusion", "run", "--prior", str(osm_path), "--local-maps", str(local), "--policy", "baseline",
                 "--out", str(out), "--overwrite"]) == 0
    assert json.loads((tmp_path / "upd.report.json").read_text())["policy"] == "baseline"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.geojson", "upd.geojson", "upd.osm",
                                                          "upd.report.json"]


def test_reproduce_refuses_an_out_folder_that_holds_its_map(tmp_path, capsys):
    out = tmp_path / "runs"
    out.mkdir()
    (out / "m.osm").write_text(OSM)  # --overwrite would delete the folder's contents, the map with them
    assert main(["fusion", "reproduce", "--map", str(out / "m.osm"), "--out", str(out), "--overwrite"]) == 2
    assert capsys.readouterr().err == (f"cleanmap fusion: error: --out {out} holds the --map input {out / 'm.osm'}; "
                                       "writing it would destroy that input: give another --out\n")
    assert (out / "m.osm").read_text() == OSM


@pytest.mark.slow
def test_fusion_run_on_a_full_disk_exits_1_in_one_line(osm_path, tmp_path):
    """The real command under a file-size limit (RLIMIT_FSIZE: what a full disk does to a writer): the
    Lanelet2 map does not fit, nothing is left, and the rerun with room writes everything."""
    import os
    import resource
    import subprocess
    import sys
    from pathlib import Path

    prior = read_lanelet2(osm_path)
    (area, _), = build_link_areas(osm_path, seed=1, n_link_areas=1, images_per_map=6)
    local = write_local_maps(tmp_path / "local.geojson", area.local_maps, frame=prior.frame)
    out = tmp_path / "upd.geojson"
    cmd = [sys.executable, "-m", "cleanmap_train", "fusion", "run", "--prior", str(osm_path), "--local-maps",
           str(local), "--policy", "baseline", "--out", str(out)]

    def small_disk():
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))  # the GeoJSON fits, the OSM does not

    root = Path(__file__).resolve().parents[2]
    full = subprocess.run(cmd, capture_output=True, text=True, cwd=root, preexec_fn=small_disk, timeout=300,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert full.returncode == 1, full.stderr
    assert full.stderr.splitlines()[-1] == (
        f"cleanmap fusion: error: {tmp_path / 'upd.osm'}: cannot write (lanelet2 could not write it: Pugixml failed "
        "to write the map (unable to create file?)); nothing was written; the run did not finish; make room and run "
        "it again")
    assert "Traceback" not in full.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.geojson"]
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=root, timeout=300)
    assert again.returncode == 0, again.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.geojson", "upd.geojson", "upd.osm",
                                                          "upd.report.json"]


def test_odd_numbers_in_flags_and_settings_are_refused(inputs, tmp_path, capsys):
    """A NaN margin let no prior lane take part (every fused lane was "added"); a NaN DBSCAN eps
    passed the `> 0` check and failed every link area; an empty --line-types read nothing."""
    prior, local = inputs
    base = _run(prior, local, "--out", str(tmp_path / "u.geojson"))
    assert main([*base, "--set", "dbscan.eps=.nan"]) == 2
    assert capsys.readouterr().err == "cleanmap fusion: error: --set: dbscan.eps: expected a finite number, got nan\n"
    assert main([*base, "--line-types", ","]) == 2
    assert capsys.readouterr().err == ("cleanmap fusion: error: --line-types ',' names no way type (e.g. "
                                       "line_thin,line_thick)\n")
    from cleanmap_train.fusion.partition import partition_link_areas

    with pytest.raises(ValueError, match=r"margin must be >= 0 m, got nan \(a finite number of metres\)"):
        partition_link_areas([], [], margin=float("nan"))
