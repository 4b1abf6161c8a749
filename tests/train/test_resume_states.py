"""A resume reads the checkpoint's optimizer, scheduler and RNG states before training starts, as
accelerate's ``load_state`` will (weights only): a broken or foreign file is one line naming it, exit 2,
where accelerate would skip broken RNG states silently (a run 2.9e-4 away from the uninterrupted one)
or fail deep in setup with a message that suggests ``weights_only=False``."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import pytest
import torch

from cleanmap_train.cli import main
from cleanmap_train.train.checkpoint import CheckpointError, check_resumable

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "recipes" / "tiny_cpu.yaml"
SMALL = ["model.overrides.vision.image_size=64", "run.batch_size=4", "data.eval_max_rows=2", "run.eval_batch_size=4",
         "run.progress_bar=false", "data.tasks=[visibility]", "data.task_repeats={}", "pretrain.steps=0",
         "tracking.report_to=[]", "run.processes=1", "run.save_steps=1", "run.save_total_limit=2"]


class Foreign:
    """An object a pickle can carry and a weights-only load refuses."""


@pytest.fixture(scope="module")
def checkpoint(dataset_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run"
    assert main(["train", "--config", str(TINY), "--data", str(dataset_dir), "--output-dir", str(out),
                 "--max-steps", "2", *SMALL]) == 0
    return out / "checkpoint-1"


def _resume(dataset_dir, copy: Path) -> int:
    return main(["train", "--config", str(TINY), "--data", str(dataset_dir), "--output-dir", str(copy.parent),
                 "--max-steps", "2", *SMALL, "--resume", str(copy)])


def _copy(checkpoint: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run" / "checkpoint-1"
    shutil.copytree(checkpoint, copy)
    return copy


def test_an_intact_checkpoint_passes(checkpoint):
    check_resumable(checkpoint)  # no error: what the trainer writes is what it reads
    assert sorted(p.name for p in checkpoint.glob("random_states_*.pkl")) == ["random_states_0.pkl"]


@pytest.mark.parametrize("broken,reason", [
    (b"", "not a weights-only torch state (empty or cut short)"),
    ("foreign", "not accelerate's RNG states (needs random_state, numpy_random_seed, torch_manual_seed; holds "
                "['epoch', 'step'])"),
    ("bad_torch_state", "an RNG state this run cannot restore ("),
])
def test_a_broken_rng_state_is_refused_before_training(checkpoint, dataset_dir, tmp_path, capsys, broken, reason):
    copy = _copy(checkpoint, tmp_path)
    rng = copy / "random_states_0.pkl"
    if broken == "foreign":
        torch.save({"step": 3, "epoch": 1}, rng)
    elif broken == "bad_torch_state":
        states = torch.load(rng, weights_only=False)
        states["torch_manual_seed"] = torch.zeros(3, dtype=torch.uint8)  # the wrong size for a generator
        torch.save(states, rng)
    else:
        rng.write_bytes(broken)
    capsys.readouterr()
    assert _resume(dataset_dir, copy) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cleanmap train: error: {rng}: {reason}") and err.count("\n") == 1, err
    assert err.endswith("; resume from another checkpoint\n")
    assert sorted(p.name for p in copy.parent.iterdir()) == ["checkpoint-1"]  # nothing trained, nothing written


def test_a_pickled_optimizer_state_is_refused_without_unpickling_it(checkpoint, dataset_dir, tmp_path, capsys):
    copy = _copy(checkpoint, tmp_path)
    opt = copy / "optimizer.bin"
    torch.save({"state": {}, "param_groups": [], "extra": Foreign()}, opt)
    with pytest.raises(CheckpointError) as err:
        check_resumable(copy)
    assert str(err.value) == (f"{opt}: not a weights-only torch state (Unsupported global: GLOBAL "
                              f"{Foreign.__module__}.Foreign was not an allowed global by default); resume from "
                              "another checkpoint")
    assert "weights_only" not in str(err.value)
    capsys.readouterr()
    assert _resume(dataset_dir, copy) == 2
    assert capsys.readouterr().err == f"cleanmap train: error: {err.value}\n"
    (copy / "scheduler.bin").write_bytes(pickle.dumps({"last_epoch": 1}))  # a plain pickle: refused too
    opt.unlink()
    assert _resume(dataset_dir, copy) == 2
    assert f"{opt}: missing; {copy} is not a complete training checkpoint" in capsys.readouterr().err
    shutil.copy(checkpoint / "optimizer.bin", opt)
    assert _resume(dataset_dir, copy) == 2
    assert f"{copy / 'scheduler.bin'}: not a weights-only torch state (" in capsys.readouterr().err
