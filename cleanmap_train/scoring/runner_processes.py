"""Scoring on every core: :func:`score_in_processes` starts the sharded processes for the caller.

:func:`cleanmap_train.scoring.runner.score_dataset` already scores as n coordinated processes
(process i takes every n-th image into its shard journal, the main one merges the shards into
the output). Here the caller does not need a launcher: N processes are started on this machine
through torch's (:func:`cleanmap_train.distributed.launch_processes`, one intra-op thread each),
each opens the model directory with the same :class:`~.settings.ScoringConfig` and runs
``score_dataset``; every id is written once and each row is the row one process writes (a row
depends on its image only: tests/scoring/test_scoring_processes.py). Each process reports its
:class:`~.runner.ScoreSummary` in a file, and the caller gets their sum.

A process that stops on the user's error (a bad input, an output written with other factors, a
locked output) reports it, and the caller raises it as that error; any other failure raises
``RuntimeError`` (the processes' tracebacks are on stderr above).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from ..distributed import launch_processes, parallel_saving
from .runner import ScoreSummary

MODULE = "cleanmap_train.scoring.runner_processes"

# ``--processes auto`` starts one process per core only where the images they split save more than
# their start costs. Measured on this project's 2-core Xeon (docs/training.md, "Every core of one
# machine"): eval/bench_cores.py scored 86.1 images/s in one process and 134.3 in two (the tiny CPU
# model, batch 32), and eval/bench_whole_machine.py's `cleanmap score` of 300 images took 13.8 s in two
# processes against 13.1 s in one, 0.7 s longer though the scoring saved 1.25 s: the start (torch's
# launcher and the two processes importing torch and loading the model, where one process loads it
# once) cost 1.95 s.
#: Seconds that starting the scoring processes costs beside scoring in the command's own process.
START_SECONDS = 1.95
#: Seconds two processes save per image scored.
SAVED_PER_IMAGE = 1 / 86.1 - 1 / 134.3


def saved_seconds(images: int, n: int) -> float:
    """The seconds ``n`` scoring processes are estimated to save over one on ``images`` images
    (:func:`cleanmap_train.distributed.parallel_saving` of :data:`SAVED_PER_IMAGE`)."""
    return parallel_saving(images * SAVED_PER_IMAGE, n)


def _errors():
    from ..locks import OutputRefused
    from .inputs import InputError
    from .writer import OutputError

    return {"InputError": InputError, "OutputError": OutputError, "OutputRefused": OutputRefused}


def score_in_processes(model_dir: str | Path, images: str | Path, out_file: str | Path, *, processes: int,
                       config, num_workers: int = 0, progress: bool = True, threads: int = 1,
                       allow_absolute_paths: bool = False) -> ScoreSummary:
    """Score the images at ``images`` (a folder, file list or ``save_to_disk`` folder) with the
    model directory ``model_dir`` into ``out_file`` in ``processes`` processes started here.

    ``config``: the :class:`~.settings.ScoringConfig` every process uses; ``num_workers``: the
    DataLoader workers of each process; ``threads``: each process's intra-op threads;
    ``allow_absolute_paths``: as :func:`~.inputs.open_inputs` takes it. Returns
    the processes' summed :class:`ScoreSummary` (``total``, ``rows_in_file`` and the duplicates
    are the main process's). Raises what ``score_dataset`` raises for the user's errors.
    """
    with tempfile.TemporaryDirectory(prefix="cleanmap-score-") as tmp:
        reports = Path(tmp)
        (reports / "config.json").write_text(config.to_json())
        args = ["--model", str(model_dir), "--images", str(images), "--out", str(out_file),
                "--config", str(reports / "config.json"), "--reports", str(reports),
                "--num-workers", str(num_workers)]
        if not progress:
            args.append("--no-progress")
        if allow_absolute_paths:
            args.append("--allow-absolute-paths")
        rc = launch_processes(processes, MODULE, args, threads=threads)
        found = sorted(reports.glob("rank-*.json"), key=lambda p: int(p.stem.split("-")[1]))
        got = [json.loads(p.read_text()) for p in found]
    failed = [r for r in got if "error" in r]
    if failed:
        kind = _errors().get(failed[0]["type"], RuntimeError)
        raise kind(failed[0]["error"])
    if rc != 0 or len(got) != processes:
        raise RuntimeError(f"scoring in {processes} processes failed (exit status {rc}); see their output above")
    main = got[0]
    return ScoreSummary(main["out"], main["total"], sum(r["skipped"] for r in got), sum(r["scored"] for r in got),
                        sum(r["errors"] for r in got), main["rows_in_file"], main["duplicate_ids"],
                        tuple(main["duplicate_examples"]), max(r["seconds"] for r in got),
                        sum(r.get("retried", 0) for r in got))


def _main(argv: list[str]) -> int:
    from ..distributed import process_state
    from .inputs import open_inputs
    from .loaders import load_scorer
    from .runner import score_dataset
    from .settings import ScoringConfig

    p = argparse.ArgumentParser(prog=f"python -m {MODULE}",
                                description="one of the scoring processes that score_in_processes started")
    for flag in ("--model", "--images", "--out", "--config", "--reports"):
        p.add_argument(flag, required=True, type=Path)
    p.add_argument("--num-workers", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--allow-absolute-paths", action="store_true")
    args = p.parse_args(argv)
    config = ScoringConfig.load(args.config)
    state = process_state(config.device)
    report = args.reports / f"rank-{state.process_index}.json"
    try:
        device = str(state.device) if config.device == "auto" else config.device
        scorer = load_scorer(args.model, config=config, device=device)
        inputs = open_inputs(args.images, allow_absolute_paths=args.allow_absolute_paths)
        summary = score_dataset(scorer, inputs, args.out, progress=not args.no_progress, state=state,
                                num_workers=args.num_workers)
    except tuple(_errors().values()) as e:
        kind = next(name for name, cls in _errors().items() if isinstance(e, cls))
        report.write_text(json.dumps({"error": str(e), "type": kind}))
        return 2
    report.write_text(json.dumps(summary.to_dict()))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
