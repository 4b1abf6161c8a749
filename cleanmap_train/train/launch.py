"""``train(recipe)``: the entry of a training run, in this process or in the processes it starts.

With ``run.processes`` other than 1 on a CPU machine, :func:`train` starts that many processes
(:mod:`.processes`, whose entry point is :mod:`.split_process`) and each step's batch is split over
them; otherwise the run is :func:`.loop.train_one_process` (docs/training.md, "Several processes and
machines"). This module sits above the loop and the process launcher, so neither imports the other.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from ..distributed import launched_world_size, parallel_saving, resolve_processes, uses_cpu
from .loop import train_one_process
from .processes import train_in_processes
from .recipe import TrainRecipe, expand_tasks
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
    (:func:`cleanmap_train.distributed.resolve_processes`, dividing ``run.batch_size``; ``auto``
    is 1 where :func:`saved_seconds` does not exceed :data:`START_SECONDS`) on a CPU machine; 1
    under an outside launcher, on a GPU machine, or for ``processes: 1``."""
    setting = recipe.run.processes
    if setting == 1 or launched_world_size() > 1 or not uses_cpu():
        if setting not in (1, "auto") and launched_world_size() == 1 and not uses_cpu():
            log.warning("run.processes=%s applies to CPU runs; on GPUs start one process per GPU with "
                        "accelerate launch", setting)
        return 1
    return resolve_processes(setting, divides=(recipe.run.batch_size,), saving=lambda n: saved_seconds(recipe, n),
                             start_seconds=START_SECONDS)


# ``run.processes: auto`` starts one process per core only where the work they split saves more
# than their start costs. Measured on this project's 2-core Xeon with eval/bench_whole_machine.py
# (300 synthetic images at 128 px, 120 + 120 steps of recipes/tiny_cpu.yaml, two processes against
# one; docs/training.md, "Every core of one machine"): the tower-token extraction took 6.5 s in one
# process and 3.2 s in two for 285 training rows and their mirrors, the prompt fine-tuning 11.3 s
# and 7.1 s for 120 steps of 16 examples, the held-out monitor 1.7 s and 0.9 s; the stages saved
# 8.3 s and the whole command took 0.9 s longer (27.8 s against 26.9 s), so the start (a second
# interpreter importing torch, transformers and timm, torch's launcher, the gloo group) cost 9.2 s.
#: Seconds that starting the processes of a training run costs beside one process.
START_SECONDS = 9.2
#: Seconds two processes save per training row on the tower-token extraction (the row and its mirror).
EXTRACT_SAVED_PER_ROW = (6.5 - 3.2) / 285
#: Seconds two processes save per example of the prompt fine-tuning (a step is ``run.batch_size`` examples).
PROMPT_SAVED_PER_EXAMPLE = (11.3 - 7.1) / (120 * 16)


def saved_seconds(recipe: TrainRecipe, n: int) -> float:
    """The seconds ``n`` processes are estimated to save over one on ``recipe``'s run: the tower
    tokens of every training row still to extract (none where the feature cache's folder already
    holds files) plus every prompt fine-tuning example (``run.max_steps`` x ``run.batch_size`` x
    accumulation), at the measured savings above. The tower pretraining runs on the main
    process in both settings and saves nothing."""
    rows = training_rows(recipe)
    extract = rows if rows and recipe.data.feature_cache and not _cache_holds_files(recipe) else 0
    examples_per_step = recipe.run.batch_size * recipe.run.gradient_accumulation_steps
    steps = recipe.run.max_steps
    if steps is None:  # whole epochs of (row, task) examples
        steps = recipe.run.num_epochs * math.ceil(rows * len(expand_tasks(recipe.data.tasks)) / examples_per_step)
    saved_by_two = extract * EXTRACT_SAVED_PER_ROW + steps * examples_per_step * PROMPT_SAVED_PER_EXAMPLE
    return parallel_saving(saved_by_two, n)


def training_rows(recipe: TrainRecipe) -> int:
    """The rows the run trains on, from the dataset's own metadata (``data.max_train_rows`` at most;
    ``data.eval_fraction`` of them held out when the dataset has no ``data.eval_split``); 0 where
    ``data.path`` is not set or holds no dataset (the run itself reports that)."""
    data = recipe.data
    if data.path is None:
        return 0
    import datasets

    try:
        ds = datasets.load_from_disk(str(data.path))
    except (FileNotFoundError, OSError, ValueError):
        return 0
    held_out = True
    if isinstance(ds, datasets.DatasetDict):
        held_out = data.eval_split not in ds
        ds = ds[data.train_split] if data.train_split in ds else next(iter(ds.values()))
    rows = len(ds)
    if held_out:
        rows -= int(round(rows * data.eval_fraction))
    return rows if data.max_train_rows is None else min(rows, data.max_train_rows)


def _cache_holds_files(recipe: TrainRecipe) -> bool:
    from .feature_cache import cache_root

    try:
        root = cache_root(recipe.data.path, recipe.data.feature_cache_dir)
    except ValueError:  # a cache folder the run itself refuses
        return False
    return root.is_dir() and any(Path(root).iterdir())
