"""Run logging: ``metrics.jsonl`` plus wandb / tensorboard through accelerate's trackers.

``metrics.jsonl`` gets one JSON line per logging step (``step``, ``epoch``, ``loss``, ``lr``, and
the evaluation metrics on evaluation steps). On resume, lines past the resumed step are dropped
first, so the file reads as one uninterrupted run. wandb runs offline unless ``WANDB_MODE`` (or
the recipe's ``tracking.wandb_mode``) says otherwise.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..jsonl import append_jsonl, jsonl_objects, read_jsonl
from .recipe import TrackingSection

METRICS_NAME = "metrics.jsonl"


class MetricsLog:
    """Append-only JSON-lines log of a run (written by the main process only)."""

    def __init__(self, output_dir: Path, enabled: bool = True):
        self.path = output_dir / METRICS_NAME
        self.enabled = enabled

    def truncate_after(self, step: int) -> None:
        """Keep only the lines with ``step <= step`` (used when a run resumes)."""
        if not self.enabled or not self.path.is_file():
            return
        kept = []
        lines = self.path.read_text().splitlines()
        for n, rec, problem in jsonl_objects(lines):
            if problem:
                raise ValueError(f"{self.path} line {n}: {problem}")
            if rec.get("step", 0) <= step:
                kept.append(lines[n - 1])
        self.path.write_text("".join(k + "\n" for k in kept))

    def write(self, record: dict) -> None:
        if self.enabled:
            append_jsonl(self.path, record)


def read_metrics(path: str | Path) -> list[dict]:
    """All records of a ``metrics.jsonl`` file (``JsonlError`` naming the file and line if malformed)."""
    return read_jsonl(path)


def tracker_init_kwargs(cfg: TrackingSection, output_dir: Path) -> dict:
    """``init_kwargs`` for ``Accelerator.init_trackers`` (wandb: mode, run name, directory)."""
    kwargs: dict = {}
    if "wandb" in cfg.report_to:
        kwargs["wandb"] = {"mode": os.environ.get("WANDB_MODE", cfg.wandb_mode), "dir": str(output_dir)}
        if cfg.run_name:
            kwargs["wandb"]["name"] = cfg.run_name
    return kwargs


def flat_config(data: dict, prefix: str = "") -> dict:
    """Nested recipe dict -> flat ``a.b`` keys with scalar values (what trackers accept)."""
    out = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flat_config(v, key + "."))
        else:
            out[key] = v if isinstance(v, (int, float, str, bool)) or v is None else json.dumps(v)
    return out
