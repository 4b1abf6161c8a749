"""A full disk while ``cleanmap train`` saves a checkpoint: one line naming the output directory and
the checkpoint kept, exit 1 (safetensors and torch.save report it in their own error types)."""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cleanmap_train.cli import main

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "recipes" / "tiny_cpu.yaml"
SMALL = ["model.overrides.vision.image_size=64", "run.batch_size=4", "data.eval_max_rows=2", "run.eval_batch_size=4",
         "run.progress_bar=false", "data.tasks=[visibility]", "data.task_repeats={}", "pretrain.steps=0",
         "tracking.report_to=[]", "run.processes=1", "run.save_steps=1", "run.save_total_limit=2"]
ENV = dict(os.environ, WANDB_MODE="offline", HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")


def _small_disk():
    resource.setrlimit(resource.RLIMIT_FSIZE, (2_000_000, 2_000_000))  # the weights fit, the optimizer state not


@pytest.mark.slow
def test_a_full_disk_while_saving_a_checkpoint_is_one_line_naming_the_one_kept(dataset_dir, tmp_path):
    out = tmp_path / "run"
    args = ["train", "--config", str(TINY), "--data", str(dataset_dir), "--output-dir", str(out), "--max-steps", "2",
            *SMALL]
    cmd = [sys.executable, "-m", "cleanmap_train", *args]
    full = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=ENV, preexec_fn=_small_disk, timeout=300)
    assert full.returncode == 1, full.stderr
    assert full.stderr.strip().splitlines()[-1] == (
        f"cleanmap train: error: {out}: cannot write (torch could not write the whole file: a full disk or a "
        "file-size limit); no checkpoint was complete; make room and run it again with --overwrite")
    assert "Traceback" not in full.stderr
    # as the line says; then a run interrupted after checkpoint-1, resumed on a disk that fills while
    # it saves checkpoint-2
    assert main([*args, "--overwrite"]) == 0
    for name in ("checkpoint-2", "final"):
        shutil.rmtree(out / name)
    resumed = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, cwd=ROOT, env=ENV,
                             preexec_fn=_small_disk, timeout=300)
    assert resumed.returncode == 1, resumed.stderr
    assert resumed.stderr.strip().splitlines()[-1].endswith(
        f"; kept {out / 'checkpoint-1'}; make room and rerun the same command with --resume to continue from it")
    assert "Traceback" not in resumed.stderr
    assert subprocess.run([*cmd, "--resume"], capture_output=True, text=True, cwd=ROOT, env=ENV,
                          timeout=300).returncode == 0
    assert (out / "checkpoint-2" / "optimizer.bin").is_file() and (out / "final" / "config.json").is_file()


@pytest.mark.slow
def test_a_full_disk_in_a_two_process_training_is_one_line_without_tracebacks(dataset_dir, tmp_path):
    """run.processes=2: each started process reports the refused write instead of a traceback, the
    launcher adds none, and the command says it in the one line of a one-process run."""
    out = tmp_path / "run"
    small = [a for a in SMALL if a != "run.processes=1"]
    cmd = [sys.executable, "-m", "cleanmap_train", "train", "--config", str(TINY), "--data", str(dataset_dir),
           "--output-dir", str(out), "--max-steps", "2", *small, "run.processes=2"]
    full = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=ENV, preexec_fn=_small_disk, timeout=600)
    assert full.returncode == 1, full.stderr[-3000:]
    assert full.stderr.strip().splitlines()[-1] == (
        f"cleanmap train: error: {out}: cannot write (torch could not write the whole file: a full disk or a "
        "file-size limit); no checkpoint was complete; make room and run it again with --overwrite")
    assert "Traceback" not in full.stderr, full.stderr[-3000:]
    assert not list(out.glob(".process-*-failed.json"))
