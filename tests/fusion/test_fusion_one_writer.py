"""``cleanmap fusion reproduce`` / ``run`` hold their ``--out``: a second writer stops at once."""

from __future__ import annotations

import json

from cleanmap_train.cli import main
from cleanmap_train.locks import lock_path


def test_reproduce_stops_at_once_while_another_process_writes_its_out(osm_path, tmp_path, capsys, lock_holder):
    out = tmp_path / "f"
    args = ["fusion", "reproduce", "--map", str(osm_path), "--out", str(out), "--link-areas", "1",
            "--maps-per-area", "3", "--images-per-map", "6", "--no-plots"]
    with lock_holder(out) as holder:
        assert main(args) == 2
        err = capsys.readouterr().err
        assert f"cleanmap fusion: error: {out} is being written by pid {holder.pid} on host" in err
        assert err.count("\n") == 1 and not out.exists()
        assert json.loads(lock_path(out).read_text())["pid"] == holder.pid  # the holder's lock is untouched


def test_run_stops_at_once_before_reading_its_inputs(tmp_path, capsys, lock_holder):
    out = tmp_path / "updated.geojson"
    with lock_holder(out) as holder:
        assert main(["fusion", "run", "--prior", str(tmp_path / "prior.geojson"), "--local-maps",
                     str(tmp_path / "local.geojson"), "--out", str(out)]) == 2
    assert f"{out} is being written by pid {holder.pid}" in capsys.readouterr().err
    assert not out.exists()


def test_reproduce_refuses_an_earlier_run_unless_overwrite(osm_path, tmp_path, capsys):
    out = tmp_path / "f"
    args = ["fusion", "reproduce", "--map", str(osm_path), "--out", str(out), "--link-areas", "1",
            "--maps-per-area", "3", "--images-per-map", "6", "--no-plots"]
    assert main(args) == 0
    table = (out / "table.json").read_text()
    capsys.readouterr()
    assert main(args) == 2  # a second run into the same directory: refused, the first result kept
    err = capsys.readouterr().err
    assert f"--out {out} already holds" in err and "table.json" in err and "--overwrite" in err
    assert (out / "table.json").read_text() == table
    (out / "table.json").write_text("{}")
    assert main([*args, "--overwrite"]) == 0
    assert "--overwrite: deleted the earlier contents" in capsys.readouterr().err
    assert json.loads((out / "table.json").read_text()) == json.loads(table)  # same seed, same table


def test_run_refuses_an_existing_out_file(tmp_path, capsys):
    out = tmp_path / "updated.geojson"
    out.write_text("{}")
    assert main(["fusion", "run", "--prior", str(tmp_path / "prior.geojson"), "--local-maps",
                 str(tmp_path / "local.geojson"), "--out", str(out)]) == 2
    assert f"--out {out} already holds updated.geojson" in capsys.readouterr().err
    assert out.read_text() == "{}"
