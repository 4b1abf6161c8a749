"""What ``cleanmap score --engine ray`` checks before Ray starts: manifests, flags, and no Ray import
for the local engine (no Ray session here)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from cleanmap_train.cli import main
from cleanmap_train.scoring.inputs import InputError, open_inputs
from cleanmap_train.scoring.manifest import open_score_inputs, read_manifest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def folder(tmp_path) -> Path:
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(3):
        Image.new("RGB", (16, 12), (40 * i, 0, 0)).save(d / f"im{i}.png")
    return d


def _jsonl(path: Path, rows: list[dict]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_a_manifest_names_the_images_of_a_folder(folder, tmp_path):
    names = sorted(p.name for p in folder.iterdir())
    jsonl = _jsonl(tmp_path / "m.jsonl", [{"id": n, "path": f"imgs/{n}"} for n in names])
    parquet = tmp_path / "m.parquet"
    pq.write_table(pa.table({"path": [f"imgs/{n}" for n in names]}), parquet)  # ids default to the paths
    from_folder = open_inputs(folder)
    from_jsonl = open_score_inputs(jsonl)
    assert [(it.id, it.path.resolve()) for it in from_jsonl] == [(it.id, it.path.resolve()) for it in from_folder]
    assert [it.id for it in open_score_inputs(parquet)] == [f"imgs/{n}" for n in names]
    assert open_score_inputs(folder).source == str(folder)  # anything else is open_inputs'
    assert from_jsonl.load(from_jsonl[0]).size == (16, 12)


def test_a_manifest_row_that_leads_out_or_is_malformed_is_one_line_naming_it(folder, tmp_path):
    cases = [
        ({"path": "../outside.png"}, "line 2: image '../outside.png' leads outside"),
        ({"path": str(folder / "im0.png")}, "line 2: image '" + str(folder / "im0.png") + "' is an absolute path"),
        ({"path": "s3://bucket/im.png"}, "line 2: 's3://bucket/im.png' is a URI"),
        ({"id": "x"}, "line 2: a manifest row needs a non-empty string 'path' (got None)"),
        ({"path": "imgs/im1.png", "id": 7}, "line 2: 'id' must be a non-empty string (got 7)"),
    ]
    for row, message in cases:
        m = _jsonl(tmp_path / "m.jsonl", [{"path": "imgs/im0.png"}, row])
        with pytest.raises(InputError) as e:
            read_manifest(m)
        assert str(e.value).startswith(f"{m} ") and message in str(e.value), str(e.value)
    m = _jsonl(tmp_path / "abs.jsonl", [{"path": str(folder / "im0.png")}])  # the user grants absolute paths
    assert read_manifest(m, allow_absolute_paths=True)[0].path == folder / "im0.png"
    (tmp_path / "bad.jsonl").write_text('{"path": "imgs/im0.png"}\n{"path": \n')
    with pytest.raises(InputError, match=r"bad\.jsonl line 2: "):
        read_manifest(tmp_path / "bad.jsonl")
    pq.write_table(pa.table({"file": ["imgs/im0.png"]}), tmp_path / "nopath.parquet")
    with pytest.raises(InputError, match=r"nopath\.parquet: a manifest needs a 'path' column \(columns: file\)"):
        read_manifest(tmp_path / "nopath.parquet")
    (tmp_path / "corrupt.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(InputError, match=r"corrupt\.parquet: cannot read the Parquet manifest"):
        read_manifest(tmp_path / "corrupt.parquet")


def test_ray_flags_need_the_ray_engine(folder, tmp_path, capsys):
    args = ["score", "--model", str(tmp_path), "--images", str(folder), "--out", str(tmp_path / "o.jsonl")]
    assert main([*args, "--actors", "2", "--actor-gpus", "1"]) == 2
    assert "--actors, --actor-gpus need --engine ray" in capsys.readouterr().err
    assert main([*args, "--engine", "ray", "--processes", "2"]) == 2
    assert "with --engine ray size the pool with --actors" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args, "--engine", "ray", "--actors", "0"])
    assert "--actors: expected auto or an integer >= 1, got '0'" in capsys.readouterr().err
    (tmp_path / "config.json").write_text('{"model_type": "no_such_scorer"}')  # refused before Ray starts
    assert main([*args, "--engine", "ray"]) == 2
    assert "no scorer registered for model_type 'no_such_scorer'" in capsys.readouterr().err


def test_the_local_engine_imports_no_ray(checkpoint, folder, tmp_path):
    code = ("import sys\nfrom cleanmap_train.cli import main\n"
            f"rc = main(['score', '--model', {str(checkpoint / 'model')!r}, '--images', {str(folder)!r}, '--out', "
            f"{str(tmp_path / 'o.jsonl')!r}, '--factors-set', 'clear_day', '--no-progress'])\n"
            "print(rc, sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.')))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.splitlines()[-1] == "0 []"
    assert (tmp_path / "o.jsonl").read_text().count("\n") == 3
