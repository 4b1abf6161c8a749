"""A few training steps of an architecture with random weights: measured peak memory and step time.

    python eval/gpu_paper_check.py                          # paper: EVA-g/14 448 + LLaMA-2-7B, bf16, GPU
    python eval/gpu_paper_check.py --arch tiny --device cpu --dtype float32   # the same code path on a CPU

The model is built directly on the device (random init, frozen base in ``--dtype``, LoRA and the
projector float32), then ``--steps`` optimizer steps run on a batch of random pixels with the
paper's prompts and answers under autocast, exactly as ``cleanmap_train.train`` computes the loss.
It prints the measured peak GPU memory and median step time beside ``memory_estimate``'s figure
and writes ``eval/results/gpu_paper_check.json``. Random weights: speed and memory do not depend
on training; nothing is downloaded.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
_DTYPES = {"bfloat16": torch.bfloat16, "float16": torch.float16, "float32": torch.float32}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arch", default="paper")
    p.add_argument("--device", default="cuda")
    p.add_argument("--dtype", default="bfloat16", choices=list(_DTYPES), help="frozen base weights and autocast")
    p.add_argument("--batch-size", type=int, default=1)
    p.add_argument("--steps", type=int, default=6)
    p.add_argument("--gradient-checkpointing", action="store_true")
    p.add_argument("--out", type=Path, default=REPO / "eval" / "results" / "gpu_paper_check.json")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    sys.path.insert(0, str(REPO))
    from cleanmap_train.factors import FACTORS
    from cleanmap_train.model import CleanMapModel, load_architecture
    from cleanmap_train.model.memory import GIB, memory_estimate

    device = torch.device(args.device)
    cuda = device.type == "cuda"
    cfg = load_architecture(args.arch, {"vision.dtype": args.dtype, "llm.dtype": args.dtype})
    torch.manual_seed(0)
    t0 = time.perf_counter()
    with device:
        model = CleanMapModel.from_config(cfg, init="random")
    build_s = time.perf_counter() - t0
    if args.gradient_checkpointing:
        model.gradient_checkpointing_enable()
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-5)
    prompts = [FACTORS[k].prompt for k in ("visibility", "blur_day", "occlusion", "degradation")]
    batch = model.tokenize([prompts[i % len(prompts)] for i in range(args.batch_size)],
                           [str(i % 11) for i in range(args.batch_size)])
    batch = {k: v.to(device) for k, v in batch.items()}
    pixels = torch.randn(args.batch_size, 3, cfg.vision.image_size, cfg.vision.image_size, device=device)
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    times, losses = [], []
    for _ in range(args.steps):
        t = time.perf_counter()
        with torch.autocast(device.type, dtype=_DTYPES[args.dtype], enabled=args.dtype != "float32"):
            loss = model(pixels, **batch).loss
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        opt.zero_grad(set_to_none=True)
        if cuda:
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
        losses.append(loss.detach().item())
    peak = torch.cuda.max_memory_allocated() if cuda else None
    est = memory_estimate(cfg, batch_size=args.batch_size, gradient_checkpointing=args.gradient_checkpointing,
                          sequence_length=batch["input_ids"].shape[1])
    report = {
        "what": f"{args.steps} training steps of architecture {cfg.name!r} with random weights",
        "device": torch.cuda.get_device_name(device) if cuda else str(device), "dtype": args.dtype,
        "batch_size": args.batch_size, "sequence_length": int(batch["input_ids"].shape[1]),
        "gradient_checkpointing": args.gradient_checkpointing, "build_seconds": round(build_s, 2),
        "median_step_seconds": statistics.median(times[1:] or times), "step_seconds": times,
        "losses": losses, "trainable_params": sum(p.numel() for p in params),
        "peak_memory_gib": None if peak is None else peak / GIB,
        "estimated_peak_gib": est.total_bytes / GIB,
    }
    print(f"| {cfg.name} on {report['device']} ({args.dtype}, batch {args.batch_size}, seq {report['sequence_length']}) | value |")
    print("|---|---|")
    print(f"| median step time | {report['median_step_seconds']:.3f} s |")
    if peak is not None:
        print(f"| measured peak memory (torch allocator) | {report['peak_memory_gib']:.2f} GiB |")
    print(f"| estimated peak (model/memory.py, incl. 1.5 GiB assumed overhead) | {report['estimated_peak_gib']:.2f} GiB |")
    print(f"| trainable parameters | {report['trainable_params'] / 1e6:.1f} M |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
