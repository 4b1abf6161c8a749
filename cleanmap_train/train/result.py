"""What a training run returns and writes beside itself (docs/architecture.md, "train").

:class:`TrainResult` and the summary file's name live here, below both the loop
(:mod:`.loop`, which writes them) and the runs that start their own processes
(:mod:`.processes`, which read them back), so neither of those imports the other's module
for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

#: The run's summary (steps, timings, last metrics), written by the main process to the output directory.
SUMMARY_NAME = "train_summary.json"


@dataclass
class TrainResult:
    """What a run did: where it wrote, how far it got, how fast, and its last metrics."""

    output_dir: Path
    final_dir: Path
    global_step: int
    total_steps: int
    last_log: dict = field(default_factory=dict)
    eval_metrics: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
