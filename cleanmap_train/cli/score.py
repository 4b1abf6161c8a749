"""``cleanmap score``: score a folder / file list / saved dataset with a model directory.

Thin: builds the :class:`ScoringConfig` (the model directory's ``scoring_config.json`` plus the
flags given), opens the scorer registered for the directory's ``model_type`` and runs
:func:`cleanmap_train.scoring.score_dataset`. Started as several processes, every process scores
its share on its own device and the shards are merged into ``--out``:

    accelerate launch --num_processes 8 -m cleanmap_train score --model DIR --images PATH --out FILE   # GPUs
    torchrun --nproc_per_node 2 -m cleanmap_train score --model DIR --images PATH --out FILE         # CPUs (gloo)

or, on a CPU machine, started by the command itself: ``--processes auto`` (one per core) or N
(:func:`cleanmap_train.scoring.runner_processes.score_in_processes`). ``--cpu-threads`` sets each
process's torch threads (default 1: on shared cores, spinning OpenMP threads slow every process).

On a local Ray or a Ray cluster, ``--engine ray`` scores on a pool of Ray actors
(:func:`cleanmap_train.scoring.ray_engine.score_on_ray`; ``--address`` joins a running cluster, the
``--actor-*`` flags size the pool); Ray is imported only then.

One run writes ``--out`` at a time: a second one stops at once, naming the holder of
``FILE.lock`` (see :mod:`cleanmap_train.locks`). ``--repair-output`` rewrites a file that holds
an id more than once with one row per id, the first kept.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .flags import add_config_flags, config_flag_values

#: The ScoringConfig fields offered as flags (help, choices and type come from the dataclass).
SCORING_FLAGS = ("factors_set", "batch_size", "variant", "visibility_route", "lane_clarity_logit", "dtype", "device")


def register(sub) -> None:
    from ..scoring.settings import ScoringConfig

    p = sub.add_parser(
        "score", help="score images for lane-visibility confidence",
        description="Score every image of PATH with a model directory; one JSONL (or Parquet) row per "
                    "image. Re-running with the same --out resumes and skips ids already written; "
                    "a second run on the same --out while one is writing it stops at once. "
                    "A scoring option left out keeps the model directory's scoring_config.json "
                    "(else the paper's defaults).")
    p.add_argument("--model", type=Path, help="model directory (an export or a checkpoint's model/); required")
    p.add_argument("--images", type=Path,
                   help="image folder (recursive), text file list, or a datasets save_to_disk folder; required")
    p.add_argument("--out", type=Path, required=True, help="output file: JSONL, or Parquet if it ends in .parquet")
    p.add_argument("--allow-absolute-paths", action="store_true",
                   help="let a saved dataset's rows name images by absolute path (default: an image given "
                        "only by its path must lie inside the dataset's folder)")
    add_config_flags(p.add_argument_group("scoring options (ScoringConfig)"), ScoringConfig, SCORING_FLAGS)
    p.add_argument("--num-workers", type=int, default=0, metavar="N",
                   help="DataLoader worker processes that decode and transform images beside the forward "
                        "passes (per process of a multi-process run; default 0: decode in the scoring process)")
    p.add_argument("--processes", type=_processes, default=1, metavar="N|auto",
                   help="on a CPU machine, score in N processes started here (auto: one per core this "
                        "command may use); every id once, the rows of one process (default 1)")
    p.add_argument("--cpu-threads", type=int, default=1, metavar="N",
                   help="torch intra-op threads of each scoring process on a CPU (default 1)")
    ray = p.add_argument_group("Ray engine (--engine ray; needs the cleanmap_train[ray] extra)")
    ray.add_argument("--engine", choices=("local", "ray"), default="local",
                     help="local: this machine's processes (the default); ray: a pool of Ray actors, each "
                          "opening the model once, on a local Ray or the cluster at --address; --images may "
                          "also be a Parquet or JSONL manifest with a 'path' (and 'id') column")
    ray.add_argument("--address", "--ray-address", dest="address", metavar="ADDR",
                     help="Ray cluster to join: auto (the cluster this node joined with ray start), HOST:6379 "
                          "or ray://HOST:10001 (default: a new local Ray)")
    ray.add_argument("--actors", type=_processes, default="auto", metavar="N|auto",
                     help="scoring actors, each with one copy of the model (auto: as many as the cluster's "
                          "CPUs, or GPUs with --actor-gpus, hold)")
    ray.add_argument("--actor-cpus", type=float, default=1.0, metavar="N", help="CPUs of each actor (default 1)")
    ray.add_argument("--actor-gpus", type=float, default=0.0, metavar="N",
                     help="GPUs of each actor (default 0; > 0 scores on cuda, fractions share a GPU)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--repair-output", action="store_true",
                   help="only rewrite --out with one row per id (the first kept) and merge its shard "
                        "journals; no --model or --images")
    p.set_defaults(func=run, kept_on_interrupt=_kept_rows)


def _kept_rows(args) -> str:
    """What an interrupted run kept: every finished batch's rows (the journal is flushed per batch)."""
    if args.repair_output:
        return f"{args.out} is as it was (it is replaced only when the repair is complete)"
    return f"the rows scored so far are in {args.out} (or its shard journals); rerun the same command to score the rest"


def _processes(text: str) -> int | str:
    import argparse

    if text == "auto":
        return text
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected auto or an integer >= 1, got {text!r}")
    return n


def run(args) -> int:
    from ..config import ConfigError
    from ..distributed import launched_world_size, process_state, resolve_processes, uses_cpu
    from ..locks import OutputRefused, check_unlocked
    from ..scoring import ScoringConfig, load_scorer, score_dataset
    from ..scoring.inputs import InputError, open_inputs
    from ..scoring.writer import OutputError, scan_output_ids
    from . import UsageError

    if args.repair_output:
        return run_repair(args)
    ray_flags = [f for f, v, default in (("--address", args.address, None), ("--actors", args.actors, "auto"),
                                         ("--actor-cpus", args.actor_cpus, 1.0), ("--actor-gpus", args.actor_gpus, 0.0))
                 if v != default]
    if args.engine == "local" and ray_flags:
        raise UsageError(f"{', '.join(ray_flags)} need --engine ray")
    if args.engine == "ray" and args.processes != 1:
        raise UsageError("--processes sets this machine's processes; with --engine ray size the pool with --actors")
    missing = [flag for flag, value in (("--model", args.model), ("--images", args.images)) if value is None]
    if missing:
        raise UsageError(f"{' and '.join(missing)} {'is' if len(missing) == 1 else 'are'} required "
                         "(only --repair-output goes without them)")
    if args.batch_size is not None and args.batch_size < 1:
        raise UsageError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.num_workers < 0:
        raise UsageError(f"--num-workers must be >= 0, got {args.num_workers}")
    if args.cpu_threads < 1:
        raise UsageError(f"--cpu-threads must be >= 1, got {args.cpu_threads}")
    if not (args.model / "config.json").is_file():
        raise UsageError(f"--model {args.model}: not a model directory (no config.json)")
    try:
        config = ScoringConfig.for_directory(args.model, **config_flag_values(args, SCORING_FLAGS))
    except ConfigError as e:
        raise UsageError(str(e)) from None
    if args.engine == "ray":
        return run_ray(args, config)
    try:
        inputs = open_inputs(args.images, allow_absolute_paths=args.allow_absolute_paths)  # a bad PATH fails fast
    except InputError as e:
        raise UsageError(str(e)) from None
    try:  # before the model loads: an --out of some other kind (a ratings file) fails fast
        scan_output_ids(args.out)
    except OutputError as e:
        raise UsageError(str(e)) from None
    if launched_world_size() == 1 and uses_cpu(config.device):
        from ..scoring.runner_processes import START_SECONDS, saved_seconds

        processes = resolve_processes(args.processes, config.device, saving=lambda n: saved_seconds(len(inputs), n),
                                      start_seconds=START_SECONDS)  # auto: 1 where the images do not pay for the start
        if processes > 1:
            return run_processes(args, config, processes)
        try:
            import torch
        except ImportError:  # a runtime without torch: the ONNX student runs in onnxruntime's threads
            pass
        else:
            torch.set_num_threads(args.cpu_threads)
    state = process_state(config.device)
    try:
        check_unlocked(args.out, is_main=state.is_main_process)  # before the model loads: a second writer stops at once
    except OutputRefused as e:
        if not state.is_main_process:  # the main process says why
            return 2
        raise UsageError(str(e)) from None
    device = str(state.device) if config.device == "auto" else config.device
    try:  # a config error (e.g. a model_type nothing registers) is the user's; any other error is a bug
        scorer = load_scorer(args.model, config=config, device=device)
    except ConfigError as e:
        raise UsageError(f"--model {args.model}: {e}") from None
    try:
        summary = score_dataset(scorer, inputs, args.out, progress=not args.no_progress, state=state,
                                num_workers=args.num_workers)
    except (InputError, OutputError) as e:
        raise UsageError(str(e)) from None
    except OutputRefused as e:
        if not state.is_main_process:  # the main process says why
            return 2
        raise UsageError(str(e)) from None
    if state.is_main_process:
        who = f"process 0 of {state.num_processes} " if state.num_processes > 1 else ""
        print(f"{who}scored {summary.scored} images ({summary.errors} unreadable, {summary.skipped} already written"
              f"{retried_note(summary)}) of {summary.total} in {args.images} -> {summary.out} "
              f"({summary.rows_in_file} rows)")
        if summary.duplicate_ids:
            print(duplicates_warning(args.out, summary.duplicate_ids, summary.duplicate_examples), file=sys.stderr)
    return 0


def run_processes(args, config, processes: int) -> int:
    """``--processes N``: the processes started here score the shards; one report."""
    from ..locks import OutputRefused, check_unlocked
    from ..scoring.inputs import InputError
    from ..scoring.runner_processes import score_in_processes
    from ..scoring.writer import OutputError
    from . import UsageError

    try:
        check_unlocked(args.out)  # before the processes start: a second writer stops at once
        summary = score_in_processes(args.model, args.images, args.out, processes=processes, config=config,
                                     num_workers=args.num_workers, progress=not args.no_progress,
                                     threads=args.cpu_threads, allow_absolute_paths=args.allow_absolute_paths)
    except (InputError, OutputError, OutputRefused) as e:
        raise UsageError(str(e)) from None
    print(f"{processes} processes scored {summary.scored} images ({summary.errors} unreadable, {summary.skipped} "
          f"already written{retried_note(summary)}) of {summary.total} in {args.images} -> {summary.out} "
          f"({summary.rows_in_file} rows)")
    if summary.duplicate_ids:
        print(duplicates_warning(args.out, summary.duplicate_ids, summary.duplicate_examples), file=sys.stderr)
    return 0


def run_ray(args, config) -> int:
    """``--engine ray``: the actors of a Ray pool score the images; the output is written here."""
    from ..config import ConfigError
    from ..locks import OutputRefused
    from ..ray_cluster import EngineError
    from ..scoring.inputs import InputError
    from ..scoring.ray_engine import score_on_ray
    from ..scoring.writer import OutputError
    from . import UsageError

    try:
        summary = score_on_ray(args.model, args.images, args.out, config=config, actors=args.actors,
                               actor_cpus=args.actor_cpus, actor_gpus=args.actor_gpus, address=args.address,
                               threads=args.cpu_threads, allow_absolute_paths=args.allow_absolute_paths,
                               progress=not args.no_progress)
    except ConfigError as e:
        raise UsageError(f"--model {args.model}: {e}") from None
    except (InputError, OutputError, OutputRefused, EngineError) as e:
        raise UsageError(str(e)) from None
    print(f"Ray actors scored {summary.scored} images ({summary.errors} unreadable, {summary.skipped} already written"
          f"{retried_note(summary)}) of {summary.total} in {args.images} -> {summary.out} ({summary.rows_in_file} rows)")
    if summary.duplicate_ids:
        print(duplicates_warning(args.out, summary.duplicate_ids, summary.duplicate_examples), file=sys.stderr)
    return 0


def retried_note(summary) -> str:
    """``", 3 error rows tried again"`` when the run scored ids whose earlier rows were errors."""
    n = getattr(summary, "retried", 0)
    return f", {n} error row{'s' if n != 1 else ''} tried again" if n else ""


def duplicates_warning(out: Path, count: int, examples: tuple[str, ...]) -> str:
    shown = ", ".join(repr(i) for i in examples) + (", ..." if count > len(examples) else "")
    return (f"warning: {out} holds {count} id(s) more than once ({shown}); no new row repeats them. "
            f"Repair the file with: cleanmap score --repair-output --out {out}  (keeps the first row of each id)")


def run_repair(args) -> int:
    from ..locks import OutputLock, OutputRefused
    from ..scoring.writer import OutputError, repair_output
    from . import UsageError

    try:
        with OutputLock(args.out):
            report = repair_output(args.out)
    except (OutputError, OutputRefused) as e:
        raise UsageError(str(e)) from None
    merged = f", merged {report['merged_shards']} shard journal(s)" if report["merged_shards"] else ""
    print(f"repaired {args.out}: {report['rows']} rows, one per id; dropped {report['duplicates_dropped']} "
          f"repeated row(s) (the first row of each id kept){merged}")
    return 0
