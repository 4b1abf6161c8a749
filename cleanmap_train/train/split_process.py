"""One of the processes that a training run started for itself (``run.processes``; docs/training.md,
"Several processes and machines").

:func:`cleanmap_train.train.processes.train_in_processes` runs ``python -m
cleanmap_train.train.split_process --recipe FILE [--resume R]`` in each process it starts; this
module reads the recipe and trains with :func:`cleanmap_train.train.loop.train_split_process`
(each step's batch split over the processes). It is an entry point: no library module imports it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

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
    train_split_process(load_recipe(args.recipe), resume=resume)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
