"""Atomic training checkpoints and resume (docs/method.md, "Training recipe of the paper";
the layout the scorer and export use).

``OUTPUT_DIR/checkpoint-N/`` holds accelerate's ``save_state`` files (trained weights, optimizer,
scheduler, RNG states), ``trainer_state.json`` (step, epoch, position in the epoch, the running
loss of the current logging window), ``recipe.yaml`` and ``model/`` (a
``CleanMapModel.save_pretrained`` directory). It is written under ``.tmp-checkpoint-N`` and
renamed when complete, so a checkpoint directory is complete or absent.

Only trained parameters (and buffers) go into the accelerate state: the frozen base is rebuilt
by the run itself (random init from the seed, or the same pretrained files), so a 7B checkpoint
is megabytes of LoRA and projector, not 13 GB of frozen weights. Loading checks the keys strictly.

Before a resume starts, :func:`check_resumable` reads the optimizer, scheduler and RNG states as
``accelerate`` will (its ``load``: ``torch.load(weights_only=True)``, nothing unpickled) and checks
that the RNG states are ones it can restore: ``load_state`` skips a broken RNG file without a word,
and the resumed run would then differ from the uninterrupted one. A file that fails is a
:class:`CheckpointError` naming it.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

from safetensors.torch import load_file

from ..model.tied import shared_keys

CHECKPOINT_RE = re.compile(r"^checkpoint-(\d+)$")
STATE_NAME = "trainer_state.json"
#: accelerate's state files that a resume reads with ``torch.load`` (``random_states_<process>.pkl``
#: beside them), and the RNG states each of those holds.
TORCH_STATE_FILES = ("optimizer.bin", "scheduler.bin")
RNG_STATE_GLOB = "random_states_*.pkl"
RNG_KEYS = ("random_state", "numpy_random_seed", "torch_manual_seed")


class CheckpointError(ValueError):
    """A checkpoint file that a resume cannot use; the message names the file and why."""


@dataclass
class TrainerState:
    """Where a run is. ``batches_in_epoch`` counts micro-batches already drawn in ``epoch``."""

    global_step: int = 0
    epoch: int = 0
    batches_in_epoch: int = 0
    window_loss_sum: float = 0.0
    window_batches: int = 0
    total_steps: int = 0

    def save(self, directory: Path) -> None:
        (directory / STATE_NAME).write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def load(cls, directory: Path) -> TrainerState:
        path = directory / STATE_NAME
        if not path.is_file():
            raise FileNotFoundError(f"{directory}: not a training checkpoint (no {STATE_NAME})")
        try:
            return cls(**json.loads(path.read_text()))
        except (json.JSONDecodeError, TypeError) as e:
            raise ValueError(f"{path}: corrupt trainer state: {e}") from None


def list_checkpoints(output_dir: Path) -> list[Path]:
    """Complete checkpoints in ``output_dir``, oldest first (temporary ones are ignored)."""
    if not output_dir.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in output_dir.iterdir() if (m := CHECKPOINT_RE.match(p.name)) and p.is_dir()]
    return [p for _, p in sorted(found)]


def resolve_resume(resume: str | bool | None, output_dir: Path) -> Path | None:
    """``--resume`` (True = the latest in ``output_dir``, or a path) -> a checkpoint directory,
    whose states are checked (:func:`check_resumable`: a :class:`CheckpointError` names a broken file)."""
    if resume in (None, False):
        return None
    if resume is True or resume == "latest":
        ckpts = list_checkpoints(output_dir)
        if not ckpts:
            raise FileNotFoundError(f"--resume: no checkpoint-N directory in {output_dir}")
        path = ckpts[-1]
    else:
        path = Path(resume)
        if not (path / STATE_NAME).is_file():
            raise FileNotFoundError(f"--resume {path}: not a complete training checkpoint (no {STATE_NAME})")
    check_resumable(path)
    return path


def _unpickling_reason(error: Exception) -> str:
    """The cause of a failed weights-only ``torch.load`` in a few words: the refused global or
    opcode (torch's own text goes on to suggest ``weights_only=False``, which this project never uses)."""
    text = str(error)
    m = re.search(r"WeightsUnpickler error:\s*(.+?)(?:\n\s*\n|Check the documentation|$)", text, re.S)
    if m:
        reason = " ".join(m.group(1).split())
        return reason.split(". ")[0].rstrip(".")
    if isinstance(error, EOFError) or not text.strip():
        return "empty or cut short"
    return f"{type(error).__name__}: {' '.join(text.split())[:160]}"


def _load_state_file(path: Path):
    """``path`` read as accelerate's ``load_state`` reads it (weights only)."""
    from accelerate.utils import load

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about the pickle protocol of a foreign file
            return load(path, map_location="cpu")
    except Exception as e:  # noqa: BLE001 - torch raises many types for a file that is no torch state
        raise CheckpointError(f"{path}: not a weights-only torch state ({_unpickling_reason(e)}); "
                              "resume from another checkpoint") from None


def _check_rng_states(path: Path, states) -> None:
    """Raise :class:`CheckpointError` unless ``states`` restores every RNG ``load_state`` sets
    (tried on fresh generators: the process's own are untouched)."""
    import numpy as np
    import torch

    if not isinstance(states, dict) or not all(k in states for k in RNG_KEYS):
        have = sorted(states) if isinstance(states, dict) else type(states).__name__
        raise CheckpointError(f"{path}: not accelerate's RNG states (needs {', '.join(RNG_KEYS)}; holds {have}); "
                              "resume from another checkpoint")
    try:
        random.Random().setstate(states["random_state"])
        np.random.RandomState().set_state(states["numpy_random_seed"])
        torch.Generator().set_state(states["torch_manual_seed"])
        for key, value in states.items():  # the accelerator's: one state per device
            if key.startswith("torch_") and key.endswith("_manual_seed") and key != "torch_manual_seed":
                for state in value if isinstance(value, (list, tuple)) else [value]:
                    if not (isinstance(state, torch.Tensor) and state.dtype == torch.uint8):
                        raise TypeError(f"{key} holds {type(state).__name__}, not a byte tensor")
    except (TypeError, ValueError, RuntimeError, IndexError) as e:
        raise CheckpointError(f"{path}: an RNG state this run cannot restore ({' '.join(str(e).split())[:160]}); "
                              "resume from another checkpoint") from None


def check_resumable(checkpoint: Path) -> None:
    """Read the checkpoint's optimizer, scheduler and RNG states as ``load_state`` will and check
    them (see the module docstring). Raises :class:`CheckpointError` naming the first file that
    is missing, is not a weights-only torch file, or holds RNG states that cannot be restored."""
    checkpoint = Path(checkpoint)
    for name in TORCH_STATE_FILES:
        path = checkpoint / name
        if not path.is_file():
            # DeepSpeed and sharded FSDP keep the state in folders of their own (pytorch_model/,
            # optimizer_0/), which their engines read
            if any(p.is_dir() for p in checkpoint.glob(f"{path.stem.split('_')[0]}*")) or \
                    (checkpoint / "pytorch_model").is_dir():
                continue
            raise CheckpointError(f"{path}: missing; {checkpoint} is not a complete training checkpoint")
        _load_state_file(path)
    rng = sorted(checkpoint.glob(RNG_STATE_GLOB))
    if not rng:
        raise CheckpointError(f"{checkpoint / 'random_states_0.pkl'}: missing; a resume without the RNG states "
                              "would not continue the run")
    for path in rng:
        _check_rng_states(path, _load_state_file(path))


def frozen_parameter_names(model) -> set[str]:
    return {n for n, p in model.named_parameters() if not p.requires_grad}


def make_state_hooks(accelerator):
    """accelerate save/load pre-hooks that keep only trained parameters and buffers in the state."""

    def save_hook(models, weights, output_dir):
        for i, (model, state) in enumerate(zip(models, weights, strict=False)):
            frozen = frozen_parameter_names(model)
            copies = shared_keys(state)  # a tied head: one copy on disk, filled again by its first key
            weights[i] = {k: v for k, v in state.items() if k not in frozen and k not in copies}

    def load_hook(models, input_dir):
        for i, model in enumerate(list(models)):
            name = "model.safetensors" if i == 0 else f"model_{i}.safetensors"
            path = Path(input_dir) / name
            if not path.is_file():
                raise FileNotFoundError(f"{path}: checkpoint weights are missing")
            # safetensors names a device by type and index only when the index means something:
            # a CPU process of a multi-process run is on "cpu:0", which it refuses
            device = accelerator.device
            state = load_file(str(path), device="cpu" if device.type == "cpu" else str(device))
            result = model.load_state_dict(state, strict=False)
            frozen = frozen_parameter_names(model)
            copies = shared_keys(model.state_dict())
            # a copy of a tied tensor comes with its first key (loaded, or frozen and not stored)
            missing = [k for k in result.missing_keys if k not in frozen and copies.get(k, k) not in frozen
                       and copies.get(k) not in state]
            if missing or result.unexpected_keys:
                raise ValueError(f"{path}: checkpoint does not match the model "
                                 f"(missing {missing[:8]}, unexpected {list(result.unexpected_keys)[:8]})")
            models.remove(model)

    return save_hook, load_hook


def commit_checkpoint(tmp_dir: Path, final_dir: Path) -> None:
    """Rename a finished temporary checkpoint into place (atomic on one filesystem)."""
    if final_dir.exists():
        shutil.rmtree(final_dir)
    os.replace(tmp_dir, final_dir)


def rotate_checkpoints(output_dir: Path, keep: int | None) -> None:
    """Delete all but the newest ``keep`` checkpoints."""
    if keep is None:
        return
    for old in list_checkpoints(output_dir)[:-keep]:
        shutil.rmtree(old)
