"""Regression: 4 optimizer steps of the tiny CPU recipe reproduce their recorded losses to 1e-4.

As torchtune's recipe regression tests do, a short run of a shipped recipe on fixed data is pinned
to the losses it gave once (CPU, float32, one thread; recorded 2026-12-17, re-recorded when the
generator's images and the held-out split moved to the per-purpose random streams of
cleanmap_train.streams, and again when the balanced mix drew every factor on its own and the
recipe gained the lane questions, and when it moved to the frozen pretrained tower read from the feature
cache, with three draws of each factor prompt per row). A change to the
model, the data pipeline, the examples, the optimiser or the loop that moves the numbers fails
here; if the change is meant, record the new values and say why in the commit.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from cleanmap_train.train import load_recipe, train
from cleanmap_train.train.trackers import read_metrics

TINY = Path(__file__).resolve().parents[2] / "recipes" / "tiny_cpu.yaml"
#: the tiny recipe at 64 px, batch 4, the prompt fine-tuning alone (no tower-pretraining stage), 4 steps
OVERRIDES = ["model.overrides.vision.image_size=64", "run.batch_size=4", "run.max_steps=4", "pretrain.steps=0",
             "data.eval_max_rows=2", "run.eval_batch_size=4", "run.logging_steps=1", "run.progress_bar=false",
             "run.save_steps=null", "tracking.report_to=[]",
             "run.processes=1"]  # one process: the recorded losses draw LoRA dropout from its one stream
#: the training loss of each of the 4 steps, and the held-out loss at the end
LOSSES = [6.293190956115723, 6.193025588989258, 5.880971908569336, 5.668140411376953]
EVAL_LOSS = 5.598351909689708
#: 1 warmup step (5% of 4, rounded up) to the peak 2e-3, then cosine to 0 over the other 3
LRS = [2e-3, 1.5e-3, 5e-4, 0.0]


@pytest.mark.skipif(torch.cuda.is_available(), reason="the losses were recorded on the CPU")
def test_tiny_recipe_four_steps_reproduce_the_recorded_losses(tmp_path, dataset_dir):
    recipe = load_recipe(TINY, [*OVERRIDES, f"data.path={dataset_dir}", f"run.output_dir={tmp_path / 'run'}",
                                f"data.feature_cache_dir={tmp_path / 'features'}"])
    result = train(recipe)
    log = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    assert [r["loss"] for r in log] == pytest.approx(LOSSES, abs=1e-4)
    assert [r["lr"] for r in log] == pytest.approx(LRS, abs=1e-12)
    assert result.eval_metrics["eval_loss"] == pytest.approx(EVAL_LOSS, abs=1e-4)
    # 38 training rows x (3 draws of each of the 5 clear_day prompts (6 of wear), less null wear/occlusion labels, + 2
    # lane-clarity draws + the lane questions their annotations answer); 2 held-out rows with one of each
    assert (result.summary["train_examples"], result.summary["eval_examples"]) == (1037, 26)
