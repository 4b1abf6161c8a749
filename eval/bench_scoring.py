"""Scoring throughput: generate-and-parse vs one forward per prompt vs the prefix-cached Scorer.

    python eval/bench_scoring.py                       # tiny + paper_layout random-weight models, CPU
    python eval/bench_scoring.py --models tiny --images 8 --repeats 5
    python eval/bench_scoring.py --models smollm2_135m   # the real 30-layer SmolLM2-135M (pretrained)

For each model (random weights, speed does not depend on training; ``smollm2_135m`` with its real
weights, so that the answers (a) parses are a real LLM's) and the same batch of real
road photos (``fixtures/real_images``, pre-transformed to pixel values once, so decoding is not
timed), all 12 prompts (11 factors + lane clarity) are scored three ways:

  (a) generate-and-parse, the way MiniGPT-v2 is used: per prompt, a full model call with greedy
      decoding of up to 3 new tokens ("10" + EOS), then the number is parsed;
  (b) one full forward per prompt reading the answer logits (Q-Align's way; first tokens only);
  (c) this Scorer: one vision pass, one prefix pass, one packed pass for all prompts, and rows.

It also times the floor of (c), its three passes measured separately (vision + prefix +
suffix/candidate tokens), and the ceiling of (c): the prompts' suffix tokens attend to the image,
so every image must run them through the LLM (tokens shared by several prompts once), and
(a) / (suffix time alone) bounds the speed-up even with a free vision pass and a free prefix.
When the prompt text outweighs the image tokens (the tiny model: 16 image tokens, 30-57 suffix
tokens per prompt) that ceiling is low.
It prints a table; JSON goes to ``eval/results/bench_scoring.json``.
Times are the median of ``--repeats`` runs after one warm-up, by default in CPU seconds of this
process on one torch thread (``--clock cpu``): on a machine shared with other jobs that is the
compute cost, where elapsed time mostly measures the neighbours (``--clock wall`` for elapsed).
Numbers are from this machine and these random-weight models, not the paper's.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
#: Architectures timed: a shipped name plus dotted overrides (random weights unless the model is
#: in PRETRAINED), and the default images per batch / timed repeats (the larger models get fewer:
#: a CPU minute per method run).
MODELS = {
    "tiny": ("tiny", {}, 8, 3),
    # the architecture the CPU recipe trains (recipes/tiny_cpu.yaml): conv tower at 128 px, LLM width 128
    "tiny_cpu": ("tiny_cpu", {}, 8, 3),
    # a real LLM: SmolLM2-135M-Instruct from its package, all 30 layers (recipes/smollm2_cpu.yaml keeps fewer)
    "smollm2_135m": ("smollm2_cpu", {"llm.num_layers": 30}, 4, 1),
    # the paper's token layout (448 px -> 1024 patches -> 256 merged image tokens, so the shared
    # prefix outweighs each prompt's suffix as with EVA-g + LLaMA-2-7B) on a CPU-sized LLM
    "paper_layout": ("tiny", {"vision.image_size": 448, "vision.timm_kwargs": {"img_size": 448},
                              "llm.config.hidden_size": 512, "llm.config.intermediate_size": 1408,
                              "llm.config.num_hidden_layers": 8, "llm.config.num_attention_heads": 8,
                              "llm.config.num_key_value_heads": 8, "llm.config.max_position_embeddings": 2048},
                     2, 1),
}


#: Models built with their real pretrained weights (both halves from their packages), not random.
PRETRAINED = {"smollm2_135m"}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=[m for m in MODELS if m not in PRETRAINED], choices=list(MODELS),
                   help="models to time (default: the random-weight ones; smollm2_135m loads SmolLM2 from its package)")
    p.add_argument("--images", type=int, default=None,
                   help="images per batch, real photos from fixtures/ (default: per model, 8 tiny / 2 paper_layout)")
    p.add_argument("--repeats", type=int, default=None, help="timed runs after the warm-up (default: per model)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: with --clock cpu, CPU seconds = compute time)")
    p.add_argument("--clock", choices=tuple(CLOCKS), default="cpu",
                   help="cpu: this process's CPU seconds (robust on a shared machine); wall: elapsed seconds")
    p.add_argument("--out", type=Path, default=REPO / "eval" / "results" / "bench_scoring.json")
    return p.parse_args(argv)


def load_images(n: int):
    from cleanmap_train.scoring.inputs import open_inputs

    inputs = open_inputs(REPO / "fixtures" / "real_images")
    photos = [it for it in inputs if "gt_binary" not in it.id and "mask" not in it.id][:n]  # photos, not masks
    if len(photos) < n:
        raise SystemExit(f"only {len(photos)} photos in fixtures/real_images, asked for {n}")
    return [inputs.load(it) for it in photos], [it.id for it in photos]


CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
CLOCK = "cpu"


def timed(fn, repeats: int) -> float:
    """Median seconds of ``fn`` over ``repeats`` runs after one warm-up, on the chosen clock."""
    clock = CLOCKS[CLOCK]
    fn()
    times = []
    for _ in range(repeats):
        t = clock()
        fn()
        times.append(clock() - t)
    return statistics.median(times)


def bench_model(name: str, images, repeats: int) -> dict:
    """Time (a), (b), (c) and the floor of (c) for one architecture on one batch of ``images``."""
    from cleanmap_train.factors import FACTORS, LANE_CLARITY_PROMPT, PROMPT_ORDER
    from cleanmap_train.model import CleanMapModel, load_architecture
    from cleanmap_train.scoring import Scorer, ScoringConfig
    from cleanmap_train.scoring.baselines import first_token_logits, generate_and_parse

    arch, overrides = MODELS[name][:2]
    torch.manual_seed(0)
    init = "pretrained" if name in PRETRAINED else "random"
    model = CleanMapModel.from_config(load_architecture(arch, overrides=overrides or None), init=init).eval()
    scorer = Scorer(model, ScoringConfig(batch_size=len(images), device="cpu"))
    px = scorer.pixel_values(images)
    prompts = [FACTORS[k].prompt for k in PROMPT_ORDER] + [LANE_CLARITY_PROMPT]
    n = len(images)
    parsed = []

    def generate():
        parsed.clear()
        for q in prompts:
            parsed.extend(generate_and_parse(model, px, q, max_new_tokens=3))

    def forward_per_prompt():
        for q in prompts:
            first_token_logits(model, px, q)

    def ours():
        scorer.score_pixel_values(px)

    t = {"a_generate_and_parse": timed(generate, repeats), "b_forward_per_prompt": timed(forward_per_prompt, repeats),
         "c_scorer": timed(ours, repeats)}
    with torch.inference_mode():
        embeds = scorer.vision_pass(px)
        floor = {"vision_pass": timed(lambda: scorer.vision_pass(px), repeats),
                 "prefix_pass": timed(lambda: scorer.prefix_pass(embeds), repeats)}
        floor["suffix_pass"] = timed(lambda: scorer.packed_pass(scorer.prefix_pass(embeds), n), repeats) - floor["prefix_pass"]
    floor_total = sum(floor.values())
    return {
        "model": name, "architecture": arch, "overrides": overrides, "init": init,
        "parameters_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 2),
        "image_tokens": model.num_image_tokens, "prefix_tokens": len(scorer.prefix_ids) + model.num_image_tokens,
        "packed_tokens": scorer.packed.length,
        "prompt_tokens_unshared": sum(len(b.tokens) for b in scorer.packed.blocks), "packed_rows": scorer.packed.rows, "prompts": len(prompts),
        "images": n, "repeats": repeats,
        "seconds": t, "images_per_s": {k: n / v for k, v in t.items()},
        "floor_seconds": {**floor, "total": floor_total},
        "ratios": {"c_vs_a_speedup": t["a_generate_and_parse"] / t["c_scorer"],
                   "c_vs_b_speedup": t["b_forward_per_prompt"] / t["c_scorer"],
                   "c_over_floor": t["c_scorer"] / floor_total,
                   # the prompts' suffix tokens attend to the image, so each image must run them
                   # (shared ones once): with a free vision pass and a free prefix, (a) / (c) would
                   # still be at most (a) / suffix time
                   "c_vs_a_ceiling": t["a_generate_and_parse"] / floor["suffix_pass"],
                   "c_vs_b_ceiling": t["b_forward_per_prompt"] / floor["suffix_pass"]},
        "generate_parse_rate": sum(v is not None for v in parsed) / max(len(parsed), 1),
    }


def table(results: list[dict]) -> str:
    lines = ["| model | params (M) | (a) generate img/s | (b) fwd/prompt img/s | (c) scorer img/s | c vs a | c vs b | "
             "floor img/s | c / floor | ceiling c vs a |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        ips, ra = r["images_per_s"], r["ratios"]
        lines.append(f"| {r['model']} | {r['parameters_m']} | {ips['a_generate_and_parse']:.2f} | "
                     f"{ips['b_forward_per_prompt']:.2f} | {ips['c_scorer']:.2f} | {ra['c_vs_a_speedup']:.1f}x | "
                     f"{ra['c_vs_b_speedup']:.1f}x | {r['images'] / r['floor_seconds']['total']:.2f} | "
                     f"{ra['c_over_floor']:.2f} | {ra['c_vs_a_ceiling']:.1f}x |")
    return "\n".join(lines)


def main(argv=None) -> int:
    global CLOCK
    args = parse_args(argv)
    CLOCK = args.clock
    torch.set_num_threads(args.threads)
    results, used = [], {}
    for m in args.models:
        n = args.images or MODELS[m][2]
        images, ids = load_images(n)
        used[m] = ids
        results.append(bench_model(m, images, args.repeats or MODELS[m][3]))
    report = {
        "data": "real road photos from fixtures/real_images (pixel values computed once, decoding not timed): "
                + "; ".join(f"{m}: {ids}" for m, ids in used.items()),
        "note": f"random-weight models except {sorted(PRETRAINED & set(args.models)) or 'none'} (pretrained "
                f"from their packages); {args.clock} seconds on this machine ({torch.get_num_threads()} torch "
                "thread(s)), not the paper's",
        "clock": args.clock,
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "torch": torch.__version__, "threads": torch.get_num_threads()},
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"data: {report['data']}\n{report['note']}\n")
    print(table(results))
    for r in results:
        f = r["floor_seconds"]
        print(f"\n{r['model']}: floor = vision {f['vision_pass']:.3f} s + prefix {f['prefix_pass']:.3f} s + "
              f"suffix/candidates {f['suffix_pass']:.3f} s = {f['total']:.3f} s per batch of {r['images']}; "
              f"(c) takes {r['seconds']['c_scorer']:.3f} s ({r['ratios']['c_over_floor']:.2f}x the floor); "
              f"(a) parsed a number in {100 * r['generate_parse_rate']:.0f}% of answers "
              f"({'random weights' if r['init'] == 'random' else 'pretrained LLM, untrained projector and LoRA'}); "
              f"ceiling of (c) with a free vision pass and prefix (suffix tokens alone): {r['ratios']['c_vs_a_ceiling']:.1f}x vs (a), "
              f"{r['ratios']['c_vs_b_ceiling']:.1f}x vs (b)")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
