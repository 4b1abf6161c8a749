"""Training-loop overhead: ``cleanmap_train.train`` vs a bare forward/backward loop on the same batches.

    python eval/bench_train.py                      # tiny_cpu recipe, 60 steps x 16, synthetic data
    python eval/bench_train.py --steps 100 --data DATASET_DIR

Both loops run the tiny CPU recipe's model (``recipes/tiny_cpu.yaml``: the ``tiny_cpu`` architecture,
a random lcnet_050 tower + tiny LLaMA with LoRA and trained embed/head) from the same seed over the same
DataLoader (same sampler, same collator, so image decoding and tokenisation are in both):

  (a) bare: ``loss = model(**batch).loss; loss.backward(); clip; AdamW.step(); scheduler.step()``
      in plain PyTorch, nothing else;
  (b) the training loop: ``train(recipe)`` (accelerate, accumulation context, metrics.jsonl every
      ``--logging-steps``, tqdm, tensorboard off), timed over its training steps only (the
      end-of-run evaluation and the final save are reported apart, not counted);
  (c) bare over pre-collated batches, to show what data loading costs inside (a).

Times are CPU seconds of this process on ``--threads`` torch threads (default 1): on a machine
shared with other jobs, elapsed time measures the neighbours; wall seconds are printed too. The
overhead goal is (b) within 10% of (a). The data are synthetic images made by
``cleanmap_train.data.synth.generate_dataset`` (not the paper's); JSON goes to
``eval/results/bench_train.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def cpu_now() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recipe", type=Path, default=REPO / "recipes" / "tiny_cpu.yaml")
    p.add_argument("--data", type=Path, help="save_to_disk dataset (default: 320 synthetic 128-px images)")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--logging-steps", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=REPO / "eval" / "results" / "bench_train.json")
    return p.parse_args(argv)


def build_model(recipe):
    """The model exactly as ``train(recipe)`` builds it (same seed, same architecture)."""
    from accelerate.utils import set_seed

    from cleanmap_train.model import CleanMapModel, load_architecture

    set_seed(recipe.run.seed)
    return CleanMapModel.from_config(load_architecture(recipe.model.architecture, recipe.model.overrides),
                                     init=recipe.model.init)


def bare_loop(recipe, batches, steps: int) -> dict:
    """Plain PyTorch over ``batches`` (an iterable of collated batches)."""
    from cleanmap_train.train.optim import build_optimizer, build_scheduler

    model = build_model(recipe)
    model.train()
    opt = build_optimizer(model, recipe.optim)
    sched = build_scheduler(opt, recipe.optim, steps)
    params = [p for p in model.parameters() if p.requires_grad]
    c0, t0, done, losses = cpu_now(), time.perf_counter(), 0, []
    for batch in batches:
        loss = model(**batch).loss
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, recipe.optim.max_grad_norm)
        opt.step()
        sched.step()
        opt.zero_grad(set_to_none=True)
        losses.append(loss.detach().item())
        done += 1
        if done == steps:
            break
    return {"steps": done, "cpu_seconds": cpu_now() - c0, "wall_seconds": time.perf_counter() - t0,
            "first_loss": losses[0], "last_loss": losses[-1]}


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    sys.path.insert(0, str(REPO))
    from cleanmap_train.train import load_recipe, train
    from cleanmap_train.train.samples import EpochSampler, InstructionCollator, training_sets

    tmp = Path(tempfile.mkdtemp(prefix="bench_train_"))
    data = args.data
    if data is None:
        from cleanmap_train.data.synth import generate_dataset

        data = tmp / "synth320"
        generate_dataset(320, seed=0, image_size=128).save_to_disk(str(data))
    overrides = [f"run.max_steps={args.steps}", f"run.batch_size={args.batch_size}",
                 f"run.logging_steps={args.logging_steps}", "run.save_steps=null", "run.progress_bar=false",
                 "data.eval_max_rows=2", f"run.cpu_threads={args.threads}", "tracking.report_to=[]"]
    recipe = load_recipe(args.recipe, overrides)
    recipe.data.path = str(data)
    recipe.run.output_dir = str(tmp / "run")

    # (b) the training loop
    result = train(recipe)
    s = result.summary
    loop = {"steps": s["steps"], "cpu_seconds": s["train_cpu_seconds"], "wall_seconds": s["train_seconds"],
            "eval_seconds": s["eval_seconds"], "last_logged_loss": result.last_log.get("loss")}

    # the same batches: train()'s example dataset, sampler order and collator
    probe = build_model(recipe)
    train_set, _ = training_sets(recipe.data, probe.image_transform)
    loader = torch.utils.data.DataLoader(train_set, batch_size=args.batch_size,
                                         sampler=EpochSampler(len(train_set), recipe.run.seed),
                                         collate_fn=InstructionCollator(probe.prompt_tokenizer),
                                         generator=torch.Generator().manual_seed(recipe.run.seed))
    bare = bare_loop(recipe, loader, args.steps)                      # (a) bare, loading included
    pre = [b for _, b in zip(range(args.steps), loader, strict=False)]
    bare_pre = bare_loop(recipe, pre, args.steps)                     # (c) bare, pre-collated

    overhead = loop["cpu_seconds"] / bare["cpu_seconds"] - 1.0
    rows = [("(a) bare forward/backward, loader included", bare),
            ("(b) cleanmap_train.train loop", loop),
            ("(c) bare forward/backward, pre-collated batches", bare_pre)]
    print(f"# training-loop overhead, {args.steps} steps x batch {args.batch_size}, recipe {args.recipe.name}, "
          f"{args.threads} thread(s), synthetic data ({data})")
    print("| loop | steps | CPU s | CPU s/step | wall s | samples/s (CPU) |")
    print("|---|---|---|---|---|---|")
    for name, r in rows:
        per = r["cpu_seconds"] / r["steps"]
        print(f"| {name} | {r['steps']} | {r['cpu_seconds']:.2f} | {per:.3f} | {r['wall_seconds']:.2f} | "
              f"{args.batch_size / per:.1f} |")
    print(f"\noverhead of (b) over (a): {100 * overhead:+.1f}% CPU (goal: within 10%); "
          f"data loading share of (a): {100 * (1 - bare_pre['cpu_seconds'] / bare['cpu_seconds']):.1f}%")
    print(f"same losses: bare first/last {bare['first_loss']:.4f}/{bare['last_loss']:.4f}, "
          f"loop last logged (mean of last {args.logging_steps}) {loop['last_logged_loss']:.4f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "what": "training-loop overhead vs bare forward/backward (synthetic data, random-init tiny model)",
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "threads": args.threads,
                    "processor": platform.processor() or platform.machine()},
        "steps": args.steps, "batch_size": args.batch_size, "recipe": str(args.recipe), "data": str(data),
        "bare": bare, "loop": loop, "bare_precollated": bare_pre, "overhead_fraction": overhead,
    }, indent=2) + "\n")
    print(f"wrote {args.out}")
    shutil.rmtree(tmp, ignore_errors=True)  # the generated data and the run directory
    return 0


if __name__ == "__main__":
    sys.exit(main())
