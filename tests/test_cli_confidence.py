import json
import subprocess
import sys

import pytest

from cleanmap_train.cli import main


def test_issue_example_json(capsys):
    assert main(["confidence", "--lane", "3", "--factor", "blur_day=1", "--factor", "illumination=5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["gcs"] == pytest.approx(1.8) and out["dpcs"] == pytest.approx(1.8)
    assert out["penalty"] == pytest.approx(1.2) and out["variant"] == "paper"


def test_clamped_and_factor_set(capsys):
    main(["confidence", "--lane", "1", "--factor", "occlusion=10", "--factor", "fog=10",
          "--factor", "rain=10", "--factor", "snow=10", "--factor", "blur_day=5", "--json", "--variant", "clamped"])
    out = json.loads(capsys.readouterr().out)
    assert out["gcs"] == 0.0 and out["penalty"] == pytest.approx(9.0)
    main(["confidence", "--lane", "9", "--factor", "rain=5", "--factors-set", "clear_day", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert out["ignored_factors"] == ["rain"] and out["dpcs"] == pytest.approx(9.0)


@pytest.mark.parametrize("argv,needle", [
    (["--lane", "12"], "visibility"),
    (["--lane", "5", "--factor", "fogg=1"], "fogg"),
    (["--lane", "5", "--factor", "fog=abc"], "fog"),
    (["--lane", "5", "--factor", "fog"], "KEY=VALUE"),
    (["--lane", "5", "--factor", "fog=-3"], "fog"),
])
def test_bad_input_exit_2_one_line(argv, needle):
    r = subprocess.run([sys.executable, "-m", "cleanmap_train", "confidence", *argv],
                       capture_output=True, text=True)
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert needle in last
