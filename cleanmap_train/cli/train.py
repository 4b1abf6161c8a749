"""``cleanmap train``: run a training recipe.

Thin: parsing and printing only; the work is :func:`cleanmap_train.train.train`. One run writes
an output directory at a time: ``cleanmap train`` holds its lock ``OUTPUT_DIR.lock``
(:mod:`cleanmap_train.locks`) while it trains, and starts in a directory that already holds files
only with ``--resume`` (continue that run) or ``--overwrite`` (delete it first, stated in the log).
"""

from __future__ import annotations

from pathlib import Path

from . import UsageError


def register(sub) -> None:
    p = sub.add_parser("train", help="train the scoring MLLM with a recipe (accelerate)",
                       description="Train with a YAML recipe. The same arguments work through "
                                   "`accelerate launch [--config_file recipes/accelerate/X.yaml] -m cleanmap_train.train`.")
    p.add_argument("--config", required=True, type=Path, help="recipe YAML (recipes/*.yaml)")
    p.add_argument("--output-dir", type=Path, help="output directory (overrides run.output_dir)")
    p.add_argument("--max-steps", type=int, help="optimizer steps (overrides run.max_steps)")
    p.add_argument("--data", type=Path, help="dataset saved with save_to_disk (overrides data.path)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="PATH",
                   help="resume the latest checkpoint in the output directory, or the given checkpoint "
                        "(without PATH, put --resume after the key=value overrides)")
    p.add_argument("--overwrite", action="store_true",
                   help="delete what the output directory holds (an earlier run) and train from the start")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="dotted recipe overrides, e.g. optim.lr=3.0e-4 (YAML needs the .0 for a float)")
    p.set_defaults(func=run_train, kept_on_write_failure=_kept, kept_on_interrupt=_kept_on_interrupt)


def _kept(args) -> str:
    """What a run that could not write kept: its newest complete checkpoint, to resume from."""
    from ..train.checkpoint import list_checkpoints

    ckpts = list_checkpoints(Path(args.output_dir)) if args.output_dir is not None else []
    if not ckpts:
        return "no checkpoint was complete; make room and run it again with --overwrite"
    return f"kept {ckpts[-1]}; make room and rerun the same command with --resume to continue from it"


def _kept_on_interrupt(args) -> str:
    """What a run stopped by Ctrl-C kept: its newest complete checkpoint, to resume from."""
    from ..train.checkpoint import list_checkpoints

    ckpts = list_checkpoints(Path(args.output_dir)) if args.output_dir is not None else []
    if not ckpts:
        return "no checkpoint was complete; rerun with --overwrite to start again"
    return f"kept {ckpts[-1]}; rerun the same command with --resume to continue from it"


def run_train(args) -> int:
    from ..distributed import is_main_process
    from ..locks import OutputRefused, locked_output
    from ..train import load_recipe, train
    from ..train.checkpoint import CheckpointError, TrainerState, resolve_resume

    for item in args.overrides:
        if "=" not in item:
            raise UsageError(f"override {item!r}: expected dotted.key=value")
    recipe = load_recipe(args.config, args.overrides)  # a ConfigError is a usage error (cli.main)
    if args.data is not None:
        recipe.data.path = str(args.data)
    if args.output_dir is not None:
        recipe.run.output_dir = str(args.output_dir)
    if args.max_steps is not None:
        if args.max_steps < 1:
            raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
        recipe.run.max_steps = args.max_steps
    if args.overwrite and args.resume is not None:
        raise UsageError("--resume continues the run in the output directory and --overwrite deletes it; give one")
    if recipe.data.path is None:
        raise UsageError("data.path is not set: give --data DIR (a datasets save_to_disk directory)")
    if not Path(recipe.data.path).exists():
        raise UsageError(f"data {recipe.data.path}: no such dataset directory")
    if not any((Path(recipe.data.path) / m).is_file() for m in ("state.json", "dataset_dict.json")):
        raise UsageError(f"data {recipe.data.path}: not a dataset saved with save_to_disk (no state.json or "
                         "dataset_dict.json); make one with cleanmap data synth, import or degrade")
    out = Path(recipe.run.output_dir)
    args.output_dir = out  # where a failed write is reported (cli.write_failure_line)
    try:  # before the lock and any work: a --resume without a usable checkpoint is the user's error
        checkpoint = resolve_resume(args.resume, out)
        state = TrainerState.load(checkpoint) if checkpoint is not None else None
    except (FileNotFoundError, CheckpointError, ValueError) as e:
        raise UsageError(str(e)) from None
    if state is not None and recipe.run.max_steps and state.total_steps != recipe.run.max_steps:
        raise UsageError(f"--resume {checkpoint}: that run has {state.total_steps} steps in all, this one "
                         f"{recipe.run.max_steps} (--max-steps or run.max_steps); the LR schedule would change "
                         f"(resume with --max-steps {state.total_steps}, or train anew with --overwrite)")
    try:
        with locked_output(out, is_main=is_main_process(),
                           prepare=lambda: _claim_output_dir(out, args.resume is not None, args.overwrite,
                                                             [("--data", recipe.data.path), ("--config", args.config)])):
            result = train(recipe, resume=args.resume)
    except OutputRefused as e:
        if not is_main_process():  # the main process says why
            return 2
        raise UsageError(str(e)) from None
    # anything else raised in training (a ValueError deep in a model, a bad dataset) is no usage
    # error: it propagates with its traceback; a ConfigError (e.g. a wrong distill.teacher) exits 2
    if not is_main_process():  # one report per run, from the main process
        return 0
    s = result.summary
    print(f"trained {result.global_step}/{result.total_steps} steps on {recipe.data.path}: "
          f"{s['steps_per_second']:.2f} steps/s, {s['samples_per_second']:.1f} samples/s, "
          f"peak RSS {s['peak_rss_mib']:.0f} MiB")
    if result.last_log:
        print(f"last training loss {result.last_log['loss']:.4f}")
    if result.eval_metrics:
        print(held_out_report(result.eval_metrics))
    print(f"model: {result.final_dir}")
    return 0


def _claim_output_dir(out: Path, resume: bool, overwrite: bool, inputs=()) -> None:
    """Under the output's lock: refuse a directory holding an earlier run unless ``resume`` or
    ``overwrite`` (see :func:`cleanmap_train.locks.claim_output`); with ``overwrite``, one that holds
    an input (``(flag, path)``: the dataset, the recipe), which the deletion would take with it."""
    from ..locks import Output, claim_output, refuse_inputs

    if overwrite:
        refuse_inputs(Output("--output-dir", out), list(inputs))
    claim_output(out, "--output-dir", overwrite=overwrite, keep=resume,
                 hint="give --resume to continue that run, --overwrite to delete it and start again, "
                      "or another --output-dir")


def held_out_report(metrics: dict) -> str:
    """The run-level held-out metrics on one line, then a table of the per-task ones
    (``eval_mae/<task>``, ``eval_mae_median/<task>``, ``eval_srcc/<task>``)."""
    overall = {k: v for k, v in metrics.items() if "/" not in k}
    lines = ["held-out: " + ", ".join(f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}"
                                      for k, v in overall.items())]
    tasks = sorted({k.split("/", 1)[1] for k in metrics if k.startswith("eval_mae/")})
    if tasks:
        lines.append(f"{'task':<18}{'MAE of E[S]':>12}{'MAE of median':>15}{'SRCC':>8}")
        for t in tasks:
            srcc = metrics.get(f"eval_srcc/{t}")
            lines.append(f"{t:<18}{metrics[f'eval_mae/{t}']:>12.3f}{metrics.get(f'eval_mae_median/{t}', float('nan')):>15.3f}"
                         f"{'-' if srcc is None else f'{srcc:.3f}':>8}")
    return "\n".join(lines)
