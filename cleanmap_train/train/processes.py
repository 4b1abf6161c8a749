"""A training run that starts its own processes on a CPU machine (``run.processes``).

:func:`train_in_processes` writes the recipe (with ``run.processes: N``) beside the run, starts
N processes through torch's launcher (:func:`cleanmap_train.distributed.launch_processes`: one
intra-op thread each, idle OpenMP threads sleep) that run ``python -m
cleanmap_train.train.split_process --recipe FILE``, waits for them, and reads their result back
from the output directory (``train_summary.json``, ``final/``). Each process trains with
:func:`cleanmap_train.train.loop.train_split_process` (:mod:`.split_process` is their entry point;
this module does not import the loop, which imports it): accelerate splits every batch of
``run.batch_size`` examples over the processes (process p takes the p-th slice of the batch one
process would take) and DDP averages their gradients over gloo, with the loss normalised by the
answer tokens of the whole batch, so a step is the one-process step up to the order of float
additions. The tower-pretraining stage runs on the main process with N threads while the others
wait (its batch norm needs the whole batch). Same results as one process, except that each
process draws its own LoRA-dropout masks (docs/training.md, "Several processes and machines").

The caller (``cleanmap train``) holds the output's lock; the processes inherit it
(:func:`cleanmap_train.distributed.launch_processes`). A process whose write the storage refuses
reports it (:mod:`.failure_reports`) instead of a traceback, and the caller raises the first
report as one :class:`~cleanmap_train.atomic.OutputWriteError` line.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from ..atomic import OutputWriteError
from ..config import save_yaml
from ..distributed import launch_processes
from .failure_reports import clear_failure_reports, read_failure_reports
from .result import SUMMARY_NAME, TrainResult

#: The recipe the started processes read, in the output directory while they run.
RECIPE_NAME = ".processes-recipe.yaml"
#: The module the started processes run (``python -m``).
MODULE = "cleanmap_train.train.split_process"
def train_in_processes(recipe, resume, n: int):
    """Train ``recipe`` in ``n`` processes started here; their :class:`~.result.TrainResult`.

    Raises ``RuntimeError`` when a process fails (its traceback is on stderr above).
    """
    out = Path(recipe.run.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    worker = dataclasses.replace(recipe, run=dataclasses.replace(recipe.run, processes=n))
    path = out / RECIPE_NAME
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    save_yaml(worker, tmp)
    tmp.replace(path)
    args = ["--recipe", str(path)]
    if resume is not None:
        args += ["--resume", "true" if resume is True else str(resume)]
    clear_failure_reports(out)  # reports of an earlier run
    try:
        rc = launch_processes(n, MODULE, args, threads=1)
    finally:
        path.unlink(missing_ok=True)
    reports = read_failure_reports(out)
    if rc != 0 and reports:  # the storage refused a write: one line (cli.write_failure_line adds what was kept)
        first = reports[0]
        raise OutputWriteError(first["error"], first.get("errno"))
    if rc != 0:
        raise RuntimeError(f"training in {n} processes failed (exit status {rc}); see their output above")
    summary = json.loads((out / SUMMARY_NAME).read_text())
    last_log = summary.get("last_log", {})
    return TrainResult(out, out / "final", summary["global_step"], summary["total_steps"], last_log,
                       {k: v for k, v in last_log.items() if k.startswith("eval_")}, summary)
