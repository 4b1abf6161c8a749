# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 3. Training and scoring the tiny model (docs/method.md, "Answer scoring from logits", "Training on a CPU")
#
# The paper fine-tunes MiniGPT-v2 (EVA ViT-g + LLaMA-2-7B, LoRA) on 8 GPUs. The same code runs here on a
# CPU with `recipes/tiny_cpu.yaml` and the tiny architecture it names (a small random conv tower, a
# 4-layer random LLaMA, a local tokenizer). Because nothing is pretrained, that recipe also trains the
# tower and the LLM's embeddings and head (the paper recipe trains only the projector and LoRA).
# **The data are synthetic and the model is trained from random weights in this notebook**; its numbers
# say how well the tiny scorer learned the generator's labels, nothing about the paper's model.

# %% tags=["parameters"]
N_TRAIN = 600        # training images
N_HELDOUT = 120      # held-out images (another seed)
PRETRAIN_STEPS = 300 # tower-pretraining steps (batch 32 images, every factor label at once)
MAX_STEPS = 150      # prompt fine-tuning steps (batch 16 of (image, task) examples)
IMAGE_SIZE = 128     # the tiny recipe's input size
EVAL_ROWS = 60       # held-out rows the training loop evaluates at the end (x 6 tasks x 11 answers)
OUT = "runs/notebooks/03_tiny"

# %%
import json
import shutil
import time
from pathlib import Path

import datasets
import matplotlib.pyplot as plt
import numpy as np

from cleanmap_train.data.labels import label_confidences
from cleanmap_train.data.synth import generate_dataset
from cleanmap_train.demo.config import resolve_path
from cleanmap_train.evaluation import metrics
from cleanmap_train.scoring import Scorer, ScoringConfig, export_checkpoint, score_dataset
from cleanmap_train.train import load_recipe, train

out = Path(OUT)
shutil.rmtree(out, ignore_errors=True)
out.mkdir(parents=True)

# %% [markdown]
# ## Data: a training set and a held-out set with different seeds

# %%
generate_dataset(N_TRAIN, seed=0, image_size=IMAGE_SIZE).save_to_disk(str(out / "train_data"))
heldout = generate_dataset(N_HELDOUT, seed=1, image_size=IMAGE_SIZE)
heldout.save_to_disk(str(out / "heldout_data"))

# %% [markdown]
# ## Train with the recipe
# `load_recipe` reads the YAML strictly (an unknown key is an error naming it); dotted overrides change
# the data path, the output directory and the length. This is what `cleanmap train --config ...` runs.

# %%
overrides = [f"data.path={out / 'train_data'}", f"run.output_dir={out / 'train'}", f"run.max_steps={MAX_STEPS}",
             f"pretrain.steps={PRETRAIN_STEPS}",
             f"data.eval_max_rows={EVAL_ROWS}", "run.save_steps=null", "tracking.report_to=[]", "run.progress_bar=false"]
if IMAGE_SIZE != 128:
    overrides.append(f"model.overrides.vision.image_size={IMAGE_SIZE}")
recipe = load_recipe(resolve_path("recipes/tiny_cpu.yaml"), overrides)
print("architecture:", recipe.model.architecture, "| tasks:", recipe.data.tasks,
      "| init:", recipe.model.init, "| first-stage steps:", recipe.pretrain.steps,
      "| tower tokens cached:", recipe.data.feature_cache)
t0 = time.perf_counter()
result = train(recipe)
print(f"{result.global_step} steps in {time.perf_counter() - t0:.0f} s; held-out monitor:",
      {k: round(v, 3) for k, v in result.eval_metrics.items() if isinstance(v, float)})
assert result.global_step == MAX_STEPS and (result.final_dir / "config.json").is_file()

# %%
log = [json.loads(line) for line in (out / "train" / "metrics.jsonl").read_text().splitlines()]
plt.figure(figsize=(4, 2.5))
plt.plot([r["step"] for r in log], [r["loss"] for r in log], marker="o", ms=3)
plt.xlabel("step")
plt.ylabel("training loss (answer tokens)");

# %% [markdown]
# ## Export: a self-contained, parity-checked model directory
# `export_checkpoint` writes config, safetensors, tokenizer and `scoring_config.json`, reopens the export
# and checks that it scores a probe batch like the checkpoint (`cleanmap export` does the same).
#
# The scoring config stored with it: the five trained factors, and C_L read as the log-odds of "clear"
# against "unclear" (`lane_clarity_logit="log_odds"`, ours). The paper's literal C_L = sigmoid(logit of
# "clear") has no fixed zero; this random-init LLM puts every logit far above 0, so the raw form gives
# C_L ~ 1 on every image (shown at the end).

# %%
report = export_checkpoint(result.final_dir, out / "model",
                           scoring_config=ScoringConfig(factors_set="clear_day", lane_clarity_logit="log_odds"))
print("parity max |delta p|:", report["parity"]["max_abs_delta_p"], "files:", report["weights"])

# %% [markdown]
# ## Score one image: distributions, C_L, VACW, DPCS
# For every factor prompt the scorer reads the 11 answers' whole-sequence probabilities (one vision pass,
# one cached prefix per image), then applies VACW and the DPCS / GCS formulas.

# %%
scorer = Scorer.from_pretrained(out / "model")
row = heldout[0]
scored = scorer.score_images([row["image"]])[0]
print("labels:", {k: row[k] for k in scored["factors"]})
print("model :", scored["factors"], f"C_L {scored['c_l']:.3f}, GCS {scored['gcs']:.2f}, DPCS {scored['dpcs']:.2f}")
fig, axes = plt.subplots(1, 2, figsize=(8, 2.6))
axes[0].imshow(row["image"])
axes[0].axis("off")
for k, p in scored["distributions"].items():
    axes[1].plot(range(11), p, marker="o", ms=3, label=k)
axes[1].set_xlabel("stored score (severity; visibility higher = better)")
axes[1].legend(fontsize=7)
fig.tight_layout()
assert all(abs(sum(p) - 1) < 1e-6 for p in scored["distributions"].values())

# %% [markdown]
# ## Score the held-out set and compare with the oracle
# `score_dataset` writes one JSONL row per image (restartable: ids already written are skipped).
# The oracle is the label-derived DPCS of the same factors.

# %%
summary = score_dataset(scorer, heldout, out / "heldout_scores.jsonl", progress=False)
rows = [json.loads(line) for line in (out / "heldout_scores.jsonl").read_text().splitlines()]
model_dpcs = np.array([r["dpcs"] for r in rows])
oracle = label_confidences(heldout, factor_set="clear_day")["dpcs"]
try:
    srcc = metrics.srcc(model_dpcs, oracle)
except metrics.UndefinedMetric as e:  # a barely trained model can answer the same for every image
    srcc = None
    print("SRCC undefined:", e)
print(f"{summary.scored} images; DPCS SRCC vs oracle DPCS: {srcc}; MAE {metrics.mae(model_dpcs, oracle):.2f}")
plt.figure(figsize=(3.2, 3.2))
plt.scatter(oracle, model_dpcs, s=8, alpha=0.6)
plt.plot([0, 10], [0, 10], "k--", lw=0.8)
plt.xlabel("oracle DPCS (labels)")
plt.ylabel("model DPCS");
assert summary.scored == N_HELDOUT and len(rows) == N_HELDOUT

# %% [markdown]
# ## The paper's raw-logit C_L on the same model

# %%
raw = Scorer.from_pretrained(out / "model", config=ScoringConfig(factors_set="clear_day", lane_clarity_logit="raw"))
raw_rows = raw.score_images([heldout[i]["image"] for i in range(min(8, N_HELDOUT))])
print("raw C_L:", [round(r["c_l"], 4) for r in raw_rows])
print("log-odds C_L:", [round(r["c_l"], 4) for r in rows[:8]])

