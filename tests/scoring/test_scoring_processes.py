"""Scoring past one process: DataLoader workers, and two processes writing one output.

* ``num_workers`` DataLoader workers decode and transform the images; the rows are those of
  decoding in the scoring process, error rows included.
* ``torchrun --nproc_per_node 2 -m cleanmap_train score`` (two CPU processes over gloo) writes
  every id exactly once, with the values one process gives; a ``kill -9`` of one of the two
  processes mid-run, then the same command again, completes the file without a duplicate.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from PIL import Image
from scoring_helpers import assert_same_values, rows_by_id

from cleanmap_train.cli import main
from cleanmap_train.scoring import Scorer, ScoringConfig, score_dataset
from cleanmap_train.scoring.writer import journal_path, read_rows, shard_paths

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, WANDB_MODE="offline", HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
N_IMAGES = 160


def _images(d: Path, n: int, bad: bool = True) -> Path:
    d.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        Image.fromarray(rng.integers(0, 255, size=(24 + i % 7, 32, 3), dtype=np.uint8)).save(d / f"im{i:04d}.png")
    if bad:
        (d / "bad.jpg").write_bytes(b"\xff\xd8 this is not a jpeg")
    return d


def test_dataloader_workers_give_the_rows_of_decoding_in_process(model, tmp_path):
    scorer = Scorer(model, ScoringConfig(factors_set=("visibility",), batch_size=3, device="cpu"))
    folder = _images(tmp_path / "imgs", 7)
    rows = {}
    for workers in (0, 2):
        out = tmp_path / f"w{workers}.jsonl"
        summary = score_dataset(scorer, folder, out, progress=False, num_workers=workers)
        assert (summary.scored, summary.errors, summary.rows_in_file) == (7, 1, 8)
        assert 0 < summary.seconds < 60  # the scoring's own time, the model's loading apart
        rows[workers] = read_rows(out)
    assert rows[2] == rows[0]  # the same bytes of every value, in the same order
    assert rows[0][0]["id"] == "bad.jpg" and set(rows[0][0]) == {"id", "error"}
    assert rows[0][0]["error"].startswith(f"{folder / 'bad.jpg'}: cannot read image: ")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(model_dir: Path, images: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
            str(_free_port()), "-m", "cleanmap_train", "score", "--model", str(model_dir), "--images", str(images),
            "--out", str(out), "--batch-size", "1", "--factors-set", "clear_day", "--no-progress"]


@pytest.fixture(scope="module")
def job(tmp_path_factory, checkpoint):
    """The images, and one process's output as the reference."""
    d = tmp_path_factory.mktemp("job")
    images = _images(d / "imgs", N_IMAGES)
    reference = d / "one.jsonl"
    assert main(["score", "--model", str(checkpoint / "model"), "--images", str(images), "--out", str(reference),
                 "--batch-size", "4", "--factors-set", "clear_day", "--no-progress"]) == 0
    return checkpoint / "model", images, rows_by_id(read_rows(reference))


def test_two_processes_write_every_id_once_with_one_process_values(job, tmp_path):
    model_dir, images, reference = job
    out = tmp_path / "two.jsonl"
    proc = subprocess.run(_two_processes(model_dir, images, out), cwd=ROOT, env=ENV, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert f"process 0 of 2 scored {N_IMAGES // 2} images" in proc.stdout
    assert proc.stdout.count("scored") == 1  # the main process reports
    assert_same_values(reference, rows_by_id(read_rows(out)))
    assert shard_paths(out) == []


def _worker(launcher: subprocess.Popen, rank: int) -> psutil.Process:
    for child in psutil.Process(launcher.pid).children(recursive=True):
        with contextlib.suppress(psutil.Error):
            if child.environ().get("RANK") == str(rank):
                return child
    raise AssertionError(f"no process of rank {rank}")


def test_kill_9_of_one_process_then_rerun_completes_without_duplicates(job, tmp_path):
    model_dir, images, reference = job
    out = tmp_path / "two.jsonl"
    cmd = _two_processes(model_dir, images, out)
    first = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    journal = journal_path(out, 1, 2)
    try:
        deadline = time.monotonic() + 300
        while not (journal.is_file() and journal.read_text().count("\n") >= 5):
            assert first.poll() is None, first.stderr.read()[-3000:]
            assert time.monotonic() < deadline, "the second process wrote no rows"
            time.sleep(0.05)
        _worker(first, 1).send_signal(signal.SIGKILL)  # the other process is stopped by the launcher
        assert first.wait(timeout=120) != 0
    finally:
        if first.poll() is None:
            first.kill()
            first.wait(timeout=30)
        first.stderr.close()
    assert not out.exists()  # the shards were not merged: the run did not finish
    left = sum(p.read_text().count("\n") for p in shard_paths(out))
    assert 5 <= left < N_IMAGES + 1
    proc = subprocess.run(cmd, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    rows = read_rows(out)
    assert len(rows) == N_IMAGES + 1
    assert_same_values(reference, rows_by_id(rows))
    assert shard_paths(out) == []


def test_processes_started_by_the_command_write_every_id_once_with_one_process_values(job, tmp_path, capsys):
    """``cleanmap score --processes 2``: the command starts the two processes itself."""
    model_dir, images, reference = job
    out = tmp_path / "two.jsonl"
    args = ["score", "--model", str(model_dir), "--images", str(images), "--out", str(out), "--batch-size", "4",
            "--factors-set", "clear_day", "--no-progress"]
    assert main([*args, "--processes", "2"]) == 0
    printed = capsys.readouterr().out
    # 160 images + 1 unreadable: process 0 takes ids 0, 2, ... (81), process 1 the other 80
    assert f"2 processes scored {N_IMAGES} images (1 unreadable, 0 already written) of {N_IMAGES + 1}" in printed
    assert f"({N_IMAGES + 1} rows)" in printed
    assert_same_values(reference, rows_by_id(read_rows(out)))
    assert shard_paths(out) == []
    # a user's error in the processes is the command's usage error (exit 2, one line)
    assert main([*args[:-3], "--factors-set", "all", "--no-progress", "--processes", "2"]) == 2
    err = capsys.readouterr().err
    assert f"{out}: rows were written with factors" in err and "Traceback" not in err


def test_processes_flag_is_auto_or_a_positive_count(job, tmp_path, capsys, lock_holder):
    model_dir, images, _ = job
    args = ["score", "--model", str(model_dir), "--images", str(images), "--out", str(tmp_path / "o.jsonl")]
    with pytest.raises(SystemExit):
        main([*args, "--processes", "0"])
    assert "--processes: expected auto or an integer >= 1, got '0'" in capsys.readouterr().err
    assert main([*args, "--cpu-threads", "0"]) == 2
    assert "--cpu-threads must be >= 1" in capsys.readouterr().err
    with lock_holder(tmp_path / "o.jsonl") as holder:  # refused before any process starts
        assert main([*args, "--processes", "2"]) == 2
    assert f"is being written by pid {holder.pid} on host" in capsys.readouterr().err
