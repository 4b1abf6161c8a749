"""Helpers of the distillation tests (imported by conftest.py and the test modules)."""

from __future__ import annotations

import json
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[2]
RECIPE = REPO / "recipes" / "distill_student.yaml"
IMAGE_SIZE = 64
TEACHER_OVERRIDES = {
    "vision.image_size": IMAGE_SIZE, "llm.config.hidden_size": 64, "llm.config.intermediate_size": 128,
    "llm.config.num_hidden_layers": 1, "llm.config.num_attention_heads": 2, "llm.config.num_key_value_heads": 2,
    "lora.r": 8, "vision.timm_kwargs": {"channels": [16, 32, 64, 128], "stem_width": 8},
}
#: The short run: the random resnet10t ablation at quarter width (CPU time; the recipe's pretrained
#: efficientnet_lite0 start is tested on its own), constant LR, no warmup, a checkpoint at step 3, held-out evaluation every step.
RUN_OVERRIDES = ["model.architecture=student_resnet10t_half", "model.init=random", "model.overrides.vision.image_size=64", "model.overrides.vision.timm_kwargs.channels=[8,16,32,64]",
                 "model.overrides.vision.timm_kwargs.stem_width=8", "run.batch_size=10", "run.save_steps=3",
            "run.eval_steps=1", "run.logging_steps=1", "run.progress_bar=false", "run.cpu_threads=1", "optim.lr=1.0e-2",
            "optim.schedule=constant", "optim.warmup_ratio=0.0", "data.eval_fraction=0.25"]


def make_teacher(directory: Path, seed: int = 0) -> Path:
    """A tiny random teacher directory (config, weights, tokenizer, scoring config: clear_day)."""
    from cleanmap_train.model import CleanMapModel, load_architecture
    from cleanmap_train.scoring import ScoringConfig

    torch.manual_seed(seed)
    model = CleanMapModel.from_config(load_architecture("tiny_conv", TEACHER_OVERRIDES), init="random")
    model.save_pretrained(directory)
    ScoringConfig(factors_set="clear_day", batch_size=20).save(directory)
    return directory


def train_cli(out: Path, teacher: Path, data: Path, *options: str) -> int:
    """``cleanmap train --config recipes/distill_student.yaml`` for 6 steps with the short-run overrides."""
    from cleanmap_train.cli import main

    return main(["train", "--config", str(RECIPE), "--data", str(data), "--output-dir", str(out),
                 "--max-steps", "6", *options, f"distill.teacher={teacher}", *RUN_OVERRIDES])


def read_metrics(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if line.strip()]
