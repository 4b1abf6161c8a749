"""eval/student_fusion.py refuses bad arguments with one usage line (exit 2), before any model is
loaded or any image rendered."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "eval" / "student_fusion.py"


@pytest.fixture(scope="module")
def student_fusion():
    spec = importlib.util.spec_from_file_location("student_fusion", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["student_fusion"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("student_fusion", None)


@pytest.fixture()
def dirs(tmp_path):
    for name in ("teacher", "student"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text('{"vision": {"image_size": 64}}')
    return tmp_path


@pytest.mark.parametrize(("extra", "says"), [
    (["--images-per-map", "0"], "--images-per-map must be >= 1, got 0"),
    (["--maps-per-area", "-2"], "--maps-per-area must be >= 1, got -2"),
    (["--n-link-areas", "0"], "--n-link-areas must be >= 1, got 0"),
    (["--image-size", "1"], "--image-size must be >= 8 px, got 1"),
    (["--seeds", "0", "-1"], "--seeds must be >= 0, got 0 -1"),
    (["--threads", "0"], "--threads must be >= 1, got 0"),
    (["--student", "MISSING"], "--student MISSING: not a model directory (no config.json)"),
    (["--map", "MISSING.osm"], "--map MISSING.osm: no such map file"),
])
def test_bad_arguments_are_one_usage_line(student_fusion, dirs, extra, says, capsys):
    argv = ["--teacher", str(dirs / "teacher"), "--student", str(dirs / "student"), "--out", str(dirs / "o.json")]
    with pytest.raises(SystemExit) as err:
        student_fusion.main(argv + extra)
    assert err.value.code == 2
    lines = [ln.split(": error: ", 1)[1] for ln in capsys.readouterr().err.splitlines() if ": error: " in ln]
    assert lines == [says]


def test_a_student_that_cannot_be_opened_is_one_line(student_fusion, dirs):
    (dirs / "student" / "config.json").write_text('{"model_type": "nobody_registers_this"}')
    (dirs / "teacher" / "config.json").write_text('{"model_type": "nobody_registers_this", "vision": {"image_size": 64}}')
    with pytest.raises(SystemExit, match=r"^student_fusion: .*no scorer registered for model_type 'nobody_registers_this'"):
        student_fusion.main(["--teacher", str(dirs / "teacher"), "--student", str(dirs / "student")])
