"""The end-to-end demo: the whole method on a CPU with no weights and no downloads (SPEC 2-8).

Stages, in order (each skips when its outputs and settings are current; see :mod:`.runner`):

1. ``table1``       the confidence math on the paper's Table 1 examples
2. ``data``         synthetic training set + held-out set with another seed
3. ``train``        the tiny scorer with ``recipes/tiny_cpu.yaml``
4. ``export``       a self-contained, parity-checked model directory
5. ``score``        the held-out set scored by the exported model
6. ``real_photos``  real fixture photos and heavily degraded copies of the highway photos
7. ``alignment``    the alignment report on the held-out set (oracle labels for humans)
8. ``fusion``       the AME protocol with the model's confidences feeding the local maps
9. ``readme``       ``README.md`` linking every table and figure, ``summary.json``
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from ..config import to_dict
from .config import DemoConfig
from .fusion_stage import stage_fusion
from .readme import stage_readme
from .real_photos import stage_real_photos
from .runner import Stage, StageContext, run_stages
from .stages import (
    HELDOUT_DIR,
    HELDOUT_SCORES,
    MODEL_DIR,
    TRAIN_DIR,
    load_demo_recipe,
    recipe_image_size,
    stage_alignment,
    stage_data,
    stage_export,
    stage_score_heldout,
    stage_table1,
    stage_train,
)

DEFAULT_COMMAND = "cleanmap demo --out runs/demo"


def _image_size(config: DemoConfig) -> dict:
    return {"image_size": recipe_image_size(config)}


def _recipe(config: DemoConfig) -> dict:
    """The resolved recipe: an edited recipe file retrains, even under the same file name."""
    return {"recipe": to_dict(load_demo_recipe(config))}


def build_stages(command: str = DEFAULT_COMMAND) -> list[Stage]:
    """The demo's stages (``command`` is quoted in the run's README as what made it)."""
    stages = [
        Stage("table1", "confidence math on the paper's Table 1 examples (SPEC 5)", stage_table1,
              ("table1.md", "table1.json")),
        Stage("data", "synthetic training and held-out sets, different seeds (SPEC 2, 6)", stage_data,
              (TRAIN_DIR, HELDOUT_DIR, "data/labels.md"), sections=("data",), derived=_image_size),
        Stage("train", "train the tiny scorer with the recipe (SPEC 6)", stage_train,
              ("train/final/config.json",), depends=("data",), sections=("train",), derived=_recipe),
        Stage("export", "export a self-contained model directory", stage_export,
              (f"{MODEL_DIR}/config.json", f"{MODEL_DIR}/scoring_config.json"), depends=("train",),
              sections=("train", "score")),
        Stage("score", "score the held-out set (SPEC 4, 5)", stage_score_heldout, (HELDOUT_SCORES,),
              depends=("data", "export"), sections=("score",)),
        Stage("real_photos", "score real photos and degraded copies of the highway photos", stage_real_photos,
              ("scores/real.jsonl", "scores/real_degraded.jsonl", "real_photos/report.json"),
              depends=("export",), sections=("score", "real")),
        Stage("alignment", "alignment report on the held-out set, oracle labels for humans (SPEC 7)",
              stage_alignment, ("alignment/report.json", "alignment/oracle_dpcs.json"),
              depends=("score",), sections=("alignment", "score")),
        Stage("fusion", "AME protocol on the Lanelet2 map with the model's confidences (SPEC 8)", stage_fusion,
              ("fusion/compare.json", "fusion/model/table.md"), depends=("export",),
              sections=("fusion", "score"), derived=_image_size),
    ]
    names = [s.name for s in stages]
    stages.append(Stage("readme", "write README.md linking every table and figure",
                        lambda ctx: stage_readme(ctx, command, names), ("README.md", "summary.json"),
                        depends=tuple(names)))
    return stages


def run_demo(out: str | Path, config: DemoConfig | None = None, *, force: bool = False,
             stages: Sequence[str] | None = None, log: TextIO | None = None,
             command: str = DEFAULT_COMMAND) -> dict[str, dict]:
    """Run the demo into ``out``; returns ``{stage: {"status", "seconds", "result"}}``.

    ``stages`` runs only the named ones (their inputs must exist); ``force`` redoes stages
    whose outputs exist. Progress goes to ``log`` (stdout by default).
    """
    ctx = StageContext(Path(out), config or DemoConfig(), log=log or sys.stdout)
    return run_stages(build_stages(command), ctx, force=force, only=stages)
