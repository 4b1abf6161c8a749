"""``cleanmap score --engine ray`` on a local Ray of 2 CPUs (one Ray session for the module).

* the rows equal the one-process scorer's (to 1e-6), error rows included (Parquet output);
* an actor killed (SIGKILL of its process) mid-run: the run completes with every id once;
* a driver killed mid-run (``cleanmap score --engine ray --address`` joined to this module's Ray):
  the rerun scores only the ids it had not written.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
from scoring_helpers import assert_same_values, rows_by_id, rows_written, scoring_job

from cleanmap_train.scoring import ScoringConfig
from cleanmap_train.scoring.ray_engine import score_on_ray
from cleanmap_train.scoring.writer import read_rows, shard_paths

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
N_IMAGES = 64
CONFIG = ScoringConfig(factors_set="clear_day", batch_size=2, device="cpu")


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray of 2 CPUs for the module (its start takes seconds)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def job(tmp_path_factory, model):
    """The tiny model's directory, a folder of images (and one unreadable), one process's rows."""
    return scoring_job(tmp_path_factory.mktemp("ray_job"), model, N_IMAGES, CONFIG)


def test_rows_equal_one_process_error_rows_included(local_ray, job, tmp_path):
    model_dir, images, reference = job
    out = tmp_path / "ray.parquet"
    summary = score_on_ray(model_dir, images, out, config=CONFIG, actors=2, progress=False)
    assert (summary.total, summary.scored, summary.errors, summary.skipped) == (N_IMAGES + 1, N_IMAGES, 1, 0)
    assert summary.rows_in_file == N_IMAGES + 1 and shard_paths(out) == []
    assert_same_values(reference, rows_by_id(read_rows(out)))
    assert reference["bad.jpg"]["error"].startswith(f"{images / 'bad.jpg'}: cannot read image: ")


def _actor_pids() -> list[int]:
    """The processes of this test's Ray that run a scoring actor (Ray names them ray::ScoringActor...)."""
    found = []
    for child in psutil.Process().children(recursive=True):
        with contextlib.suppress(psutil.Error):
            if "ScoringActor" in " ".join(child.cmdline()):
                found.append(child.pid)
    return found


def test_an_actor_killed_mid_run_leaves_every_id_once(local_ray, job, tmp_path):
    model_dir, images, reference = job
    out = tmp_path / "ray.jsonl"
    killed: dict = {}

    earlier = set(_actor_pids())  # the last run's actors may still be on their way out

    def kill_one_actor():  # as soon as the pool has written a few rows: most of the run is still to do
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if rows_written(out) >= 4:
                for pid in (p for p in _actor_pids() if p not in earlier):
                    rows = rows_written(out)
                    with contextlib.suppress(ProcessLookupError):  # ended since it was listed: the next
                        os.kill(pid, signal.SIGKILL)
                        killed.update(rows=rows, pid=pid)
                        return
            time.sleep(0.002)

    watcher = threading.Thread(target=kill_one_actor)
    watcher.start()
    summary = score_on_ray(model_dir, images, out, config=CONFIG, actors=2, progress=False)
    watcher.join()
    assert "pid" in killed, "no actor process was found to kill"
    assert 4 <= killed["rows"] < N_IMAGES, killed  # killed mid-run
    with contextlib.suppress(psutil.NoSuchProcess):  # gone, or dead and not yet reaped
        assert psutil.Process(killed["pid"]).status() == psutil.STATUS_ZOMBIE, killed
    assert (summary.scored, summary.errors, summary.rows_in_file) == (N_IMAGES, 1, N_IMAGES + 1)
    assert_same_values(reference, rows_by_id(read_rows(out)))


def test_a_rerun_after_a_killed_driver_scores_only_what_is_missing(local_ray, job, tmp_path):
    model_dir, images, reference = job
    out = tmp_path / "ray.jsonl"
    address = ray.get_runtime_context().gcs_address
    cmd = [sys.executable, "-m", "cleanmap_train", "score", "--engine", "ray", "--address", address,
           "--model", str(model_dir), "--images", str(images), "--out", str(out), "--batch-size", "1",
           "--factors-set", "clear_day", "--device", "cpu", "--actors", "2", "--no-progress"]
    driver = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              env=dict(os.environ, RAY_ADDRESS=""))
    try:
        deadline = time.monotonic() + 300  # a second interpreter and two actors import torch on busy cores
        while rows_written(out) < 5:
            assert driver.poll() is None, driver.stderr.read()[-3000:]
            assert time.monotonic() < deadline, "the driver wrote no rows"
            time.sleep(0.005)
        driver.send_signal(signal.SIGKILL)
        assert driver.wait(timeout=30) == -signal.SIGKILL
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait(timeout=30)
        driver.stderr.close()
    kept = read_rows(out)  # whole rows only: a cut-short last line is dropped
    done = [r for r in kept if "error" not in r]  # an error row is tried again
    assert 5 <= len(kept) < N_IMAGES + 1
    summary = score_on_ray(model_dir, images, out, config=CONFIG, actors=1, progress=False)
    assert (summary.skipped, summary.retried) == (len(done), len(kept) - len(done))
    assert summary.scored + summary.errors == N_IMAGES + 1 - len(done)
    rows = read_rows(out)
    assert len(rows) == N_IMAGES + 1
    assert_same_values(reference, rows_by_id(rows))
