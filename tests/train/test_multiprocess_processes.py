"""``run.processes``: one ``cleanmap train`` starts its own CPU processes and trains what one
process trains with the same recipe (the same batch of ``run.batch_size`` examples per step, split
over the processes; the loss normalised by the whole batch's answer tokens).

The reference is one process with the same settings and no accumulation (unlike
``test_multiprocess.py``, whose outside launcher gives each process a batch of its own). LoRA
dropout is 0: each process draws its own masks. A ``kill -9`` of the command and every process it
started, then the same command with ``--resume``, ends on the same weights.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import psutil
import pytest
from safetensors.torch import load_file

from cleanmap_train import distributed
from cleanmap_train.cli import main
from cleanmap_train.train.launch import processes_to_start
from cleanmap_train.train.recipe import load_recipe
from cleanmap_train.train.trackers import read_metrics

TINY = Path(__file__).resolve().parents[2] / "recipes" / "tiny_cpu.yaml"
STEPS = 12
# the tiny CPU recipe at 64 px; 32 training rows x 2 tasks = 16 batches of 4 an epoch
RUN = ["model.overrides.vision.image_size=64", "model.overrides.lora.dropout=0.0", "run.batch_size=4",
       "data.eval_fraction=0.2", "data.tasks=[visibility, lane_clarity]", "data.task_repeats={}",
       "data.eval_max_rows=2", "run.eval_batch_size=4", "run.logging_steps=1", "run.progress_bar=false",
       "pretrain.steps=2", "pretrain.batch_size=4", "run.save_steps=null", "tracking.report_to=[]"]


def _weights(final: Path) -> dict[str, object]:
    return {f"{f.relative_to(final)}:{k}": v for f in sorted(final.rglob("*.safetensors"))
            for k, v in load_file(str(f)).items()}


def _max_difference(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


def _train(dataset_dir, out, processes) -> None:
    assert main(["train", "--config", str(TINY), "--data", str(dataset_dir), "--output-dir", str(out),
                 "--max-steps", str(STEPS), *RUN, f"run.processes={processes}"]) == 0


@pytest.fixture(scope="module")
def one_process(tmp_path_factory, dataset_dir) -> Path:
    """The reference: the same recipe in one process."""
    out = tmp_path_factory.mktemp("one") / "run"
    _train(dataset_dir, out, 1)
    return out


@pytest.mark.slow
def test_two_started_processes_train_what_one_process_trains(one_process, dataset_dir, tmp_path, capsys):
    one, two = one_process, tmp_path / "two"
    capsys.readouterr()
    _train(dataset_dir, two, 2)
    printed = capsys.readouterr().out
    assert printed.count(f"trained {STEPS}/{STEPS} steps") == 1  # the parent reports the processes' result
    a, b = read_metrics(one / "metrics.jsonl"), read_metrics(two / "metrics.jsonl")
    assert [r["step"] for r in b] == list(range(1, STEPS + 1))  # one line per step: one writer
    for x, y in zip(a, b, strict=True):  # measured: |delta loss| <= 5e-7 over 20 steps
        assert y["loss"] == pytest.approx(x["loss"], abs=2e-4), x["step"]
        assert y["lr"] == pytest.approx(x["lr"], abs=1e-12)
    assert b[-1]["eval_loss"] == pytest.approx(a[-1]["eval_loss"], abs=2e-4)
    assert _max_difference(_weights(one / "final"), _weights(two / "final")) < 1e-5  # measured 3.3e-6
    summary = json.loads((two / "train_summary.json").read_text())
    assert summary["processes"] == 2 and summary["global_step"] == STEPS and summary["train_examples"] == 64
    assert json.loads((two / "pretrain" / "summary.json").read_text())["threads"] == 2  # the stage's threads
    assert sorted(p.name for p in two.iterdir()) == sorted(p.name for p in one.iterdir())  # no recipe left


@pytest.mark.slow
def test_kill_9_of_the_started_processes_then_resume_ends_on_the_one_process_weights(one_process, dataset_dir,
                                                                                      tmp_path, wait_for):
    """``kill -9`` of ``cleanmap train`` and every process it started after a checkpoint; the same
    command with ``--resume`` ends on the weights of one uninterrupted process."""
    one, two = one_process, tmp_path / "two"
    cmd = [sys.executable, "-m", "cleanmap_train", "train", "--config", str(TINY), "--data", str(dataset_dir),
           "--output-dir", str(two), "--max-steps", str(STEPS), *RUN, "run.processes=2", "run.save_steps=4"]
    env = dict(os.environ, WANDB_MODE="offline", HF_HUB_OFFLINE="1")
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: any(two.glob("checkpoint-*")), "the first checkpoint", first)
        tree = [psutil.Process(first.pid), *psutil.Process(first.pid).children(recursive=True)]
        assert len(tree) >= 4  # cleanmap train, the launcher, two training processes
        for proc in tree:
            with contextlib.suppress(psutil.NoSuchProcess):
                proc.send_signal(signal.SIGKILL)
        psutil.wait_procs(tree, timeout=30)
    finally:
        if first.poll() is None:
            first.kill()
        first.wait(timeout=30)
        first.stderr.close()
    assert not (two / "final").exists()
    killed_at = int(next(two.glob("checkpoint-*")).name.split("-")[1])
    assert 0 < killed_at < STEPS
    assert main(["train", "--config", str(TINY), "--data", str(dataset_dir), "--output-dir", str(two),
                 "--max-steps", str(STEPS), *RUN, "run.processes=2", "run.save_steps=4", "--resume"]) == 0
    assert [r["step"] for r in read_metrics(two / "metrics.jsonl")] == list(range(1, STEPS + 1))
    summary = json.loads((two / "train_summary.json").read_text())
    assert summary["resumed_from"].startswith(str(two / "checkpoint-")) and summary["steps"] < STEPS
    assert _max_difference(_weights(one / "final"), _weights(two / "final")) < 1e-5


def test_processes_auto_is_the_cores_that_divide_the_batch(monkeypatch):
    monkeypatch.setattr(distributed, "uses_cpu", lambda device="auto": True)
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    for cores, batch, want in ((2, 16, 2), (3, 16, 2), (8, 12, 6), (1, 16, 1), (5, 7, 1)):
        monkeypatch.setattr(distributed, "available_cores", lambda c=cores: c)
        recipe = load_recipe(TINY, ["run.processes=auto", f"run.batch_size={batch}"])
        assert processes_to_start(recipe) == want, (cores, batch)
    assert processes_to_start(load_recipe(TINY, ["run.processes=1"])) == 1
    assert processes_to_start(load_recipe(TINY, ["run.processes=4", "run.batch_size=8"])) == 4
    with pytest.raises(ValueError, match=r"processes=3 does not divide the batch size\(s\) \[16\]"):
        processes_to_start(load_recipe(TINY, ["run.processes=3", "run.batch_size=16"]))
    monkeypatch.setenv("WORLD_SIZE", "2")  # under an outside launcher this process is one of its processes
    assert processes_to_start(load_recipe(TINY, ["run.processes=auto"])) == 1
    monkeypatch.delenv("WORLD_SIZE")
    monkeypatch.setattr(distributed, "uses_cpu", lambda device="auto": False)  # GPUs: one process per GPU
    assert distributed.resolve_processes("auto", divides=(16,)) == 1


def test_processes_must_be_auto_or_positive():
    with pytest.raises(Exception, match="processes"):
        load_recipe(TINY, ["run.processes=0"])
    with pytest.raises(Exception, match="processes"):
        load_recipe(TINY, ["run.processes=many"])
