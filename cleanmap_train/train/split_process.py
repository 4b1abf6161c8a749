"""One of the processes that a training run started for itself (``run.processes``; docs/training.md,
"Several processes and machines").

:func:`cleanmap_train.train.processes.train_in_processes` runs ``python -m
cleanmap_train.train.split_process --recipe FILE [--resume R]`` in each process it starts; this
module reads the recipe and trains with :func:`cleanmap_train.train.loop.train_split_process`
(each step's batch split over the processes). It is an entry point: no library module imports it.

A write the storage refuses (a full disk, a file-size limit) is the command's one line, not a
traceback of each process: the process writes what failed to ``OUTPUT_DIR/.process-<rank>-failed.json``
(:func:`cleanmap_train.train.failure_reports.write_failure_report`) and exits 1; the command raises it as
one :class:`~cleanmap_train.atomic.OutputWriteError` once every process has stopped. The other
processes then fail in their next collective (the peer is gone); such a failure, after another
process's report, is no traceback either.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..atomic import OutputWriteError, write_failure_cause
from .failure_reports import FAILURE_GLOB, write_failure_report
from .loop import train_split_process
from .recipe import load_recipe


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m cleanmap_train.train.split_process",
                                description="one of the processes of a training run that started them "
                                "(train.processes.train_in_processes)")
    p.add_argument("--recipe", required=True, type=Path)
    p.add_argument("--resume", default=None, help="'true' (the latest checkpoint) or a checkpoint path")
    args = p.parse_args(argv)
    resume = True if args.resume == "true" else args.resume
    recipe = load_recipe(args.recipe)
    try:
        train_split_process(recipe, resume=resume)
    except Exception as e:
        out, rank = Path(recipe.run.output_dir), int(os.environ.get("RANK", "0"))
        cause = write_failure_cause(e)
        if cause is not None or isinstance(e, OutputWriteError):
            write_failure_report(out, rank, e, cause)
            return 1
        if any(out.glob(FAILURE_GLOB)):  # another process could not write and stopped: this follows from it
            return 1
        raise  # anything else is a bug: its traceback
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
