"""One writer per run directory: ``cleanmap train`` refuses a directory that holds a run unless
``--resume`` or ``--overwrite``, a second run stops at once naming the first, and a ``kill -9``
followed by ``--resume`` finishes the run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cleanmap_train.cli import main
from cleanmap_train.config import save_yaml
from cleanmap_train.locks import lock_path, output_contents
from cleanmap_train.train.trackers import read_metrics

ROOT = Path(__file__).resolve().parents[2]
DISTILL = ROOT / "recipes" / "distill_student.yaml"


@pytest.fixture
def recipe_file(tmp_path, dataset_dir, tiny_recipe):
    """``recipe_file(**run_fields)``: the tests' tiny recipe (conftest) as a YAML file for the CLI,
    training into ``tmp_path / "run"``."""
    def write(**run) -> Path:
        path = tmp_path / "recipe.yaml"
        save_yaml(tiny_recipe(tmp_path / "run", dataset_dir, logging_steps=1, progress_bar=False, **run), path)
        return path
    return write


def _earlier_run(out: Path) -> dict[str, str]:
    """A finished run's files (as a dict name -> text) written into ``out``."""
    files = {"metrics.jsonl": '{"step": 1, "loss": 9.5}\n', "final/config.json": "{}\n", "train_summary.json": "{}\n"}
    for name, text in files.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    return files


def test_a_directory_holding_a_run_is_refused_and_named(tmp_path, recipe_file, capsys):
    out = tmp_path / "run"
    files = _earlier_run(out)
    args = ["train", "--config", str(recipe_file(max_steps=2))]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert (f"cleanmap train: error: --output-dir {out} already holds final/, metrics.jsonl, train_summary.json; "
            "give --resume to continue that run, --overwrite to delete it") in err
    assert err.count("\n") == 1
    assert {n: (out / n).read_text() for n in files} == files and not lock_path(out).exists()
    assert main([*args, "--overwrite", "--resume"]) == 2
    assert "give one" in capsys.readouterr().err
    (tmp_path / "empty" / "logs" / "x").mkdir(parents=True)
    assert output_contents(tmp_path / "empty") == []  # empty folders (a start that failed) hold no run
    assert output_contents(out) == ["final/", "metrics.jsonl", "train_summary.json"]


@pytest.mark.slow
def test_overwrite_replaces_the_earlier_run_and_says_so(tmp_path, recipe_file, capsys):
    out = tmp_path / "run"
    _earlier_run(out)
    assert main(["train", "--config", str(recipe_file(max_steps=2)), "--overwrite"]) == 0
    printed = capsys.readouterr().err
    assert f"--overwrite: deleted the earlier contents of {out} (final/, metrics.jsonl, train_summary.json)" in printed
    assert [r["step"] for r in read_metrics(out / "metrics.jsonl")] == [1, 2]  # only the new run's lines
    assert json.loads((out / "train_summary.json").read_text())["steps"] == 2
    assert (out / "final" / "config.json").read_text() != "{}\n"


def test_distillation_and_training_stop_at_once_while_another_process_holds_the_directory(
        tmp_path, dataset_dir, recipe_file, capsys, lock_holder):
    out = tmp_path / "run"
    with lock_holder(out) as holder:
        for config, extra in ((DISTILL, ["--data", str(dataset_dir), "--output-dir", str(out),
                                         "distill.teacher=" + str(tmp_path / "teacher")]),
                              (recipe_file(max_steps=2), ["--overwrite"])):
            assert main(["train", "--config", str(config), *extra]) == 2
            err = capsys.readouterr().err
            assert f"cleanmap train: error: {out} is being written by pid {holder.pid} on host" in err
    assert not out.exists()



@pytest.mark.slow
def test_a_second_run_stops_at_once_and_a_kill_9_then_resume_finishes_the_run(tmp_path, recipe_file, capsys, wait_for):
    out = tmp_path / "run"
    args = ["train", "--config", str(recipe_file(max_steps=20, save_steps=2, save_total_limit=1))]
    env = dict(os.environ, WANDB_MODE="offline", HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    first = subprocess.Popen([sys.executable, "-m", "cleanmap_train", *args], cwd=ROOT, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: any(out.glob("checkpoint-*")), "its first checkpoint", first)
        capsys.readouterr()
        for extra in ([], ["--overwrite"]):  # started a few seconds later into the same directory
            t0 = time.perf_counter()
            assert main([*args, *extra]) == 2
            assert time.perf_counter() - t0 < 5
            err = capsys.readouterr().err
            assert f"{out} is being written by pid {first.pid} on host" in err and err.count("\n") == 1
        assert first.poll() is None, "the first run must still be training"
        os.kill(first.pid, signal.SIGKILL)
        first.wait(timeout=30)
    finally:
        if first.poll() is None:
            first.kill()
        first.stderr.close()
    assert not (out / "final").exists() and any(out.glob("checkpoint-*"))
    assert json.loads(lock_path(out).read_text())["pid"] == first.pid  # left behind by the kill
    assert main(args) == 2  # the killed run's directory is still refused without --resume ...
    err = capsys.readouterr().err
    assert f"took over the lock {lock_path(out)} left by pid {first.pid}" in err and "already holds checkpoint-" in err
    assert main([*args, "--resume"]) == 0  # ... and resumed with it
    printed = capsys.readouterr()
    assert "trained 20/20 steps" in printed.out
    assert [r["step"] for r in read_metrics(out / "metrics.jsonl")] == list(range(1, 21))  # one run's lines
    summary = json.loads((out / "train_summary.json").read_text())
    assert summary["resumed_from"].startswith(str(out / "checkpoint-")) and 0 < summary["steps"] < 20
    assert not lock_path(out).exists()
