"""The end-to-end demo: the whole method on a CPU with no weights and no downloads.

Stages, in order (each skips when its outputs and settings are current; see :mod:`.runner`);
method references are to ``docs/method.md`` by section heading:

1. ``table1``       the confidence math on the paper's Table 1 examples ("GCS and DPCS")
2. ``data``         training set: synthetic images of the balanced mix plus degraded copies of the
                    real *training* photos (``fixtures/real_images/split.json``) and the training
                    clip's CULane frames; held-out set:
                    synthetic images with another seed ("Synthetic data")
3. ``train``        the tiny scorer with ``recipes/tiny_cpu.yaml``: the frozen pretrained tower's
                    tokens computed once, the projector trained on the factor labels
                    (``train/pretrain/``), then the prompt fine-tuning ("Training on a CPU")
4. ``export``       a self-contained, parity-checked model directory
5. ``score``        the held-out set scored by the exported model, also with the paper's raw C_L
                    ("Answer scoring from logits", "Lane clarity C_L and S_L")
6. ``real_photos``  the held-out real photos of the fixed split and degraded copies of them:
                    how often a clear photo's S_L / E[S] ranks above a degraded one's
   ``culane``       real CULane frames of held-out clips: lane questions against CULane's lines, and
                    day vs night AUROC of the illumination / visibility / DPCS scores
7. ``alignment``    the alignment report on the held-out set (oracle labels for humans) and the
                    per-factor table, beside generic image measures of the same images and of the
                    real-photo stage's photos ("Evaluation")
8. ``fusion``       the AME protocol with the model's confidences feeding the local maps
                    ("Fusion policies", "AME")
9. ``deploy``       a student distilled from the exported model, in ONNX (float32 and static int8),
                    on the held-out set and real photos beside the teacher: agreement, speed, size
                    ("Known differences from the paper")
    ``fusion_student`` the ONNX student (float32, int8) on the fusion stage's traversals: AME per
                    policy, and whether it picks the teacher's local maps (seq1, seq3)
10. ``readme``      ``README.md`` linking every table and figure, ``summary.json``
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from ..config import to_dict
from .config import DemoConfig
from .culane_stage import stage_culane
from .deploy_stage import stage_deploy
from .fusion_stage import stage_fusion, stage_fusion_student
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


def _data_inputs(config: DemoConfig) -> dict:
    """The data stage also reads the real training photos of ``real.root``'s split."""
    return {**_image_size(config), "real_root": config.real.root}


def _recipe(config: DemoConfig) -> dict:
    """The resolved recipe: an edited recipe file retrains, even under the same file name."""
    return {"recipe": to_dict(load_demo_recipe(config))}


def build_stages(command: str = DEFAULT_COMMAND) -> list[Stage]:
    """The demo's stages (``command`` is quoted in the run's README as what made it)."""
    stages = [
        Stage("table1", "confidence math on the paper's Table 1 examples (docs/method.md, GCS and DPCS)",
              stage_table1, ("table1.md", "table1.json")),
        Stage("data", "synthetic training set (balanced mix) + degraded real training photos, synthetic "
              "held-out set with another seed (docs/method.md, Synthetic data)", stage_data,
              (TRAIN_DIR, HELDOUT_DIR, "data/labels.md"), sections=("data",), derived=_data_inputs),
        Stage("train", "train the tiny scorer: tower pretraining, then prompt fine-tuning (docs/method.md, "
              "Training on a CPU)", stage_train, ("train/final/config.json", "train/train_summary.json"),
              depends=("data",), sections=("train",), derived=_recipe),
        Stage("export", "export a self-contained model directory", stage_export,
              (f"{MODEL_DIR}/config.json", f"{MODEL_DIR}/scoring_config.json"), depends=("train",),
              sections=("train", "score")),
        Stage("score", "score the held-out set (docs/method.md, Answer scoring from logits)", stage_score_heldout,
              (HELDOUT_SCORES,), depends=("data", "export"), sections=("score",)),
        Stage("real_photos", "score the held-out real photos and degraded copies; clear-above-degraded ordering",
              stage_real_photos,
              ("scores/real.jsonl", "scores/real_degraded.jsonl", "real_photos/report.json", "real_photos/report.md",
               "real_photos/photos.png", "real_photos/examples.png"),
              depends=("export",), sections=("score", "real")),
        Stage("culane", "lane questions and day-vs-night AUROC on held-out CULane frames", stage_culane,
              ("culane/lane_questions/lane_questions.json", "culane/lane_questions/lane_questions.md",
               "culane/day_night/categorical.json", "culane/day_night/categorical.md"),
              depends=("export",), sections=("real",)),
        Stage("alignment", "alignment report and per-factor table on the held-out set, oracle labels for humans "
              "(docs/method.md, Evaluation)", stage_alignment,
              ("alignment/report.json", "alignment/oracle_dpcs.json", "alignment/factor_table.json",
               "alignment/factor_table.md", "alignment/real_peers.json", "alignment/real_peers.md"),
              depends=("score", "real_photos"), sections=("alignment", "score", "real")),
        Stage("fusion", "AME protocol on the Lanelet2 map with the model's confidences (docs/method.md, Fusion "
              "policies, AME)", stage_fusion,
              ("fusion/compare.json", "fusion/model/table.md"), depends=("export",),
              sections=("fusion", "score"), derived=_image_size),
        Stage("deploy", "distil a student from the exported model, export it to ONNX, score the held-out sets "
              "beside the teacher (agreement, speed, size)", stage_deploy, ("deploy/report.json", "deploy/report.md"),
              depends=("data", "export", "score", "real_photos"), sections=("deploy", "real", "score"),
              derived=_image_size),
        Stage("fusion_student", "the deploy stage's ONNX student on the fusion stage's traversals: the maps it "
              "picks beside the teacher's", stage_fusion_student, ("fusion/student_compare.json",
                                                                  "fusion/student_compare.md"),
              depends=("fusion", "deploy"), sections=("fusion", "deploy", "score"), derived=_image_size),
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
