"""The real entry points: ``cleanmap train``, ``accelerate launch -m cleanmap_train.train``, ``cleanmap model info``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cleanmap_train.cli import main
from cleanmap_train.model import CleanMapModel
from cleanmap_train.train.trackers import read_metrics

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "recipes" / "tiny_cpu.yaml"
# shrink the tiny CPU recipe to a few seconds: 64 px images, small batches, 2 held-out rows
SMALL = ["model.overrides.vision.image_size=64", "run.batch_size=4", "data.eval_max_rows=2",
         "run.eval_batch_size=4", "run.logging_steps=1", "run.progress_bar=false", "data.tasks=[visibility]",
         "data.task_repeats={}", "pretrain.steps=2", "pretrain.batch_size=4"]


@pytest.mark.slow
def test_cleanmap_train_then_accelerate_launch_resume(tmp_path, dataset_dir, capsys):
    out = tmp_path / "run"
    rc = main(["train", "--config", str(TINY), "--data", str(dataset_dir), "--output-dir", str(out),
               "--max-steps", "2", *SMALL, "run.save_steps=1", "run.save_total_limit=2",
               "tracking.report_to=[tensorboard, wandb]"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "trained 2/2 steps" in printed and "held-out: eval_loss=" in printed
    assert [r["step"] for r in read_metrics(out / "metrics.jsonl")] == [1, 2]
    assert sorted(p.name for p in out.glob("checkpoint-*")) == ["checkpoint-1", "checkpoint-2"]
    assert list((out / "logs").rglob("events.out.tfevents.*")), "tensorboard wrote no events"
    assert list(out.rglob("offline-run-*")), "wandb did not write an offline run"
    assert CleanMapModel.from_pretrained(out / "final").num_image_tokens == 4  # a 4x4 token grid, 4 merged
    # the same arguments through accelerate, resuming checkpoint-1 into a new output directory
    out2 = tmp_path / "resumed"
    env = dict(os.environ, WANDB_MODE="offline", HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "accelerate.commands.launch", "--cpu", "--num_processes", "1",
           "--num_machines", "1", "--mixed_precision", "no", "--dynamo_backend", "no",
           "-m", "cleanmap_train.train", "--config", str(TINY), "--data", str(dataset_dir),
           "--output-dir", str(out2), "--max-steps", "2", "--resume", str(out / "checkpoint-1"), *SMALL,
           "tracking.report_to=[]"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "trained 2/2 steps" in proc.stdout
    summary = json.loads((out2 / "train_summary.json").read_text())
    assert summary["steps"] == 1 and summary["resumed_from"].endswith("checkpoint-1")
    assert (out2 / "final" / "config.json").is_file()


def test_cli_errors_are_one_line_usage_errors(tmp_path, dataset_dir, capsys):
    assert main(["train", "--config", str(TINY), "--data", str(dataset_dir), "run.max_stepz=3"]) == 2
    assert "run.max_stepz: unknown key" in capsys.readouterr().err
    assert main(["train", "--config", str(TINY), "--data", str(tmp_path / "missing")]) == 2
    assert "no such dataset directory" in capsys.readouterr().err
    assert main(["train", "--config", str(tmp_path / "none.yaml")]) == 2
    assert "no such config file" in capsys.readouterr().err
    assert main(["train", "--config", str(TINY), "--data", str(dataset_dir), "--output-dir", str(tmp_path / "o"),
                 "--resume"]) == 2
    assert "no checkpoint-N directory" in capsys.readouterr().err


def test_model_info_reports_the_paper_memory(tmp_path, capsys):
    assert main(["model", "info", "--arch", "paper", "--json", str(tmp_path / "m.json")]) == 0
    text = capsys.readouterr().out
    assert "| trainable parameters | 56.6 M |" in text and "fits a 24 GiB card | yes" in text
    est = json.loads((tmp_path / "m.json").read_text())
    assert est["llm_params"] == 6_738_415_616 and est["num_image_tokens"] == 256
    assert main(["model", "info", "--arch", "nope"]) == 2


def test_held_out_report_puts_each_task_beside_the_median_answer():
    from cleanmap_train.cli.train import held_out_report

    text = held_out_report({"eval_loss": 0.5, "eval_examples": 360, "eval_mae": 1.5,
                            "eval_mae/blur_day": 1.28, "eval_mae_median/blur_day": 0.88, "eval_srcc/blur_day": 0.2,
                            "eval_mae/visibility": 1.4, "eval_mae_median/visibility": 3.2})
    lines = text.splitlines()
    assert lines[0] == "held-out: eval_loss=0.5000, eval_examples=360, eval_mae=1.5000"
    assert lines[2].split() == ["blur_day", "1.280", "0.880", "0.200"]
    assert lines[3].split() == ["visibility", "1.400", "3.200", "-"]  # no SRCC: a constant side


@pytest.mark.slow
def test_resume_with_another_max_steps_is_one_line_before_training(tmp_path, dataset_dir, capsys):
    out = tmp_path / "run"
    base = ["train", "--config", str(TINY), "--data", str(dataset_dir), "--output-dir", str(out), *SMALL,
            "run.save_steps=1", "tracking.report_to=[]"]
    assert main([*base, "--max-steps", "1"]) == 0
    capsys.readouterr()
    assert main([*base, "--max-steps", "3", "--resume"]) == 2
    err = capsys.readouterr().err
    assert err == (f"cleanmap train: error: --resume {out / 'checkpoint-1'}: that run has 1 steps in all, this one 3 "
                   "(--max-steps or run.max_steps); the LR schedule would change (resume with --max-steps 1, or "
                   "train anew with --overwrite)\n")
