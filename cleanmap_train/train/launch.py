"""``train(recipe)``: the entry of a training run, in this process or in the processes it starts.

With ``run.processes`` other than 1 on a CPU machine, :func:`train` starts that many processes
(:mod:`.processes`, whose entry point is :mod:`.split_process`) and each step's batch is split over
them; otherwise the run is :func:`.loop.train_one_process` (docs/training.md, "Several processes and
machines"). This module sits above the loop and the process launcher, so neither imports the other.
"""

from __future__ import annotations

import logging

from ..distributed import launched_world_size, resolve_processes, uses_cpu
from .loop import train_one_process
from .processes import train_in_processes
from .recipe import TrainRecipe
from .result import TrainResult

log = logging.getLogger(__name__)


def train(recipe: TrainRecipe, resume: str | bool | None = None) -> TrainResult:
    """Run (or resume: ``True`` = latest checkpoint, or a checkpoint path) a training recipe.

    ``run.processes`` N > 1 (or ``auto`` on a machine with several cores) on a CPU: the run
    starts N processes (:func:`.processes.train_in_processes`) and returns their result; under an
    outside launcher (``accelerate launch``, ``torchrun``) this process is one of its processes.
    """
    n = processes_to_start(recipe)
    if n > 1:
        return train_in_processes(recipe, resume, n)
    return train_one_process(recipe, resume)


def processes_to_start(recipe: TrainRecipe) -> int:
    """How many processes :func:`train` starts for ``recipe``: ``run.processes`` resolved
    (:func:`cleanmap_train.distributed.resolve_processes`, dividing ``run.batch_size``) on a CPU
    machine; 1 under an outside launcher, on a GPU machine, or for ``processes: 1``."""
    setting = recipe.run.processes
    if setting == 1 or launched_world_size() > 1 or not uses_cpu():
        if setting not in (1, "auto") and launched_world_size() == 1 and not uses_cpu():
            log.warning("run.processes=%s applies to CPU runs; on GPUs start one process per GPU with "
                        "accelerate launch", setting)
        return 1
    return resolve_processes(setting, divides=(recipe.run.batch_size,))
