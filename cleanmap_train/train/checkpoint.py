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
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

from safetensors.torch import load_file

CHECKPOINT_RE = re.compile(r"^checkpoint-(\d+)$")
STATE_NAME = "trainer_state.json"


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
    """``--resume`` (True = the latest in ``output_dir``, or a path) -> a checkpoint directory."""
    if resume in (None, False):
        return None
    if resume is True or resume == "latest":
        ckpts = list_checkpoints(output_dir)
        if not ckpts:
            raise FileNotFoundError(f"--resume: no checkpoint-N directory in {output_dir}")
        return ckpts[-1]
    path = Path(resume)
    if not (path / STATE_NAME).is_file():
        raise FileNotFoundError(f"--resume {path}: not a complete training checkpoint (no {STATE_NAME})")
    return path


def frozen_parameter_names(model) -> set[str]:
    return {n for n, p in model.named_parameters() if not p.requires_grad}


def make_state_hooks(accelerator):
    """accelerate save/load pre-hooks that keep only trained parameters and buffers in the state."""

    def save_hook(models, weights, output_dir):
        for i, (model, state) in enumerate(zip(models, weights, strict=False)):
            frozen = frozen_parameter_names(model)
            weights[i] = {k: v for k, v in state.items() if k not in frozen}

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
            missing = [k for k in result.missing_keys if k not in frozen]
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
