# Trains the tiny scoring model on 2 CPU cores in under 10 minutes, in two stages.
# Run:
#   cleanmap train --config recipes/tiny_cpu.yaml --data DATASET_DIR --output-dir runs/tiny_cpu
# after making the data with
#   cleanmap data synth --n 4000 --seed 0 --image-size 128 --num-proc 2 --out DATASET_DIR
# (`make demo` also adds degraded copies of the real training photos, see cleanmap_train/demo).
# Not the paper's model: a random conv tower (timm lcnet_050, cleanmap_train/model/configs/
# tiny_cpu.json) and a 4-layer random LLaMA of width 128 (docs/method.md, "Training on a CPU").
# The paper fine-tunes a pretrained MLLM; nothing here is pretrained, so a first stage (pretrain:)
# trains the tower and projector on the factor labels with one linear read-out per factor, then
# the prompt fine-tuning (the paper's recipe: cross-entropy on the answers) trains the projector,
# LoRA and the random LLM's embed_tokens / lm_head over the frozen tower.
# What was tried (synthetic data, 4,000 training images at 128 px, held-out images of another
# seed, SRCC of E[S] with the label; "read-out" = the stage-1 linear read-outs, no LLM):
#   * one stage, tower trained through the LLM only (the earlier recipe, natural mix, 1,200 steps
#     of 16): visibility 0.84, but blur 0.18, illumination 0.20, wear 0.19, occlusion 0.32, each
#     worse than always answering the median label: the model answered the mix's mode;
#   * balanced mix, stage 1 alone (1,500 steps of 32, read-out): blur 0.90, illumination 0.96,
#     visibility 0.88, wear 0.67, occlusion 0.78 (14 min on a loaded machine);
#   * the same with wear and vehicles drawn apart from the image's level (read-out): wear 0.30,
#     occlusion 0.76, visibility 0.82: heavy wear then mostly sits under fog or darkness that hides
#     it, so the balanced mix keeps them on the level;
#   * stage 1 of 600 steps, then 800 prompt steps: the LLM reads the tower out about as well as the
#     linear read-out (blur 0.91, illumination 0.89, visibility 0.85 on 60 held-out rows);
#   * this recipe with 16 unmerged visual tokens and 16 instead of 8 real copies per photo (a full
#     demo run): wear 0.65, occlusion 0.70, but S_L 0.81 and DPCS 0.38 against 0.85 and 0.63: kept 4.
# Then the factors drawn on their own (the balanced mix, data/conditions.py) and wear/occlusion null
# where the paint cannot be seen (synth.paint_observable); 4,000 synthetic images only, 1,200 + 800 steps,
# one process, SRCC on 400 natural-mix (fleet-like) images of seed 7 (eval/factor_learning.py):
#   * the tied mix (the earlier recipe, the demo of 2026-12-17): blur 0.57, illumination 0.80, wear 0.09,
#     occlusion 0.36, visibility 0.78: its wear and occlusion prompts answered "10 minus visibility";
#   * the balanced (independent) mix: blur 0.50, illumination 0.85, wear 0.42, occlusion 0.60,
#     visibility 0.85 (balanced mix, seed 7: 0.75 / 0.88 / 0.40 / 0.77 / 0.81);
#   * the same with the lane questions (data.tasks += lane_questions: tower read-outs for the closed
#     ones in stage 1, the prompts in stage 2; same steps): blur 0.51, illumination 0.82, wear 0.44,
#     occlusion 0.55, visibility 0.88, DPCS 0.57: within the intervals (+-0.06) of the run without,
#     at no extra time. Kept, as the paper's first stage; they do not make wear readable at this size.
# Wear stays the weakest factor (0.4-0.45): at 128 px a tower trained for 20 CPU minutes does not tell
# erased paint from paint it cannot see. Measured 2026-12-18 on this 2-core machine with other jobs beside
# it (11.4 min for the run with lane questions at load 3-8).
# Synthetic results, not the paper's.

model:                             # which architecture, how it starts, what trains
  architecture: tiny_cpu_random_tower  # random lcnet_050 tower at 128 px + tiny LLaMA + local tiny tokenizer
  init: random                     # explicit random init of tower and LLM from the seed
  overrides:                       # architecture keys changed for this recipe (nested)
    vision:                        # the vision tower
      frozen: true                 # fixed in the prompt fine-tuning; the pretrain stage trains it first
    lora:                          # LoRA
      modules_to_save: [embed_tokens, lm_head]  # the random LLM's embeddings and head train in full
  gradient_checkpointing: false    # not needed at this size

data:                              # the dataset and the (row, task) examples drawn from it
  path: null                       # give --data DIR (a datasets save_to_disk directory)
  tasks: [clear_day, lane_clarity, lane_questions]  # the daytime factor set (5 prompts), the C_L prompt, the lane questions
  task_repeats: {lane_clarity: 2}  # two graded lane-clarity draws per row
  lane_clarity_target: graded      # "clear" with probability visibility / 10: C_L tracks visibility
  train_split: train               # split used when the directory holds a DatasetDict
  eval_split: validation           # held-out split if present, else eval_fraction of the rows
  eval_fraction: 0.05              # 5% of the rows held out for the end-of-run metrics
  split_seed: 0                    # seed of the held-out split
  eval_max_rows: 100               # held-out images evaluated at the end (one scorer pass each)
  max_train_rows: null             # every training row
  num_workers: 0                   # decode in the training process (2 cores)

pretrain:                          # stage 1: tower + projector + per-factor read-outs on the labels
  steps: 1200                      # optimizer steps (x 32 images, each supervising every factor)
  batch_size: 32                   # images per step
  lr: 2.0e-3                       # peak AdamW LR (5% warmup, cosine to 0)
  weight_decay: 0.01               # on matrices only
  warmup_ratio: 0.05               # of the stage's steps
  hflip: true                      # mirror half the images (labels are mirror-invariant)
  logging_steps: 50                # loss entries in OUTPUT_DIR/pretrain/summary.json

optim:                             # stage 2: AdamW and the learning-rate schedule
  lr: 2.0e-3                       # max LR for a randomly initialised tiny model
  weight_decay: 0.01               # not applied to biases and norm weights
  betas: [0.9, 0.999]              # AdamW betas
  eps: 1.0e-8                      # AdamW epsilon
  schedule: cosine                 # cosine decay after warmup, as in the paper
  warmup_ratio: 0.05               # linear warmup over 5% of all steps, as in the paper
  max_grad_norm: 1.0               # gradient clipping

run:                               # length, batching, precision, logging, evaluation, checkpoints
  output_dir: runs/tiny_cpu        # checkpoints, metrics.jsonl, final/
  seed: 0                          # set before the model and its LoRA are created
  num_epochs: 1                    # upper bound; max_steps ends the run first
  max_steps: 800                   # prompt fine-tuning steps (x batch 16 (row, task) examples)
  batch_size: 16                   # examples per step
  eval_batch_size: 16              # held-out images per scorer pass
  gradient_accumulation_steps: 1   # no accumulation
  mixed_precision: 'no'            # float32 on the CPU
  logging_steps: 10                # one metrics.jsonl line per 10 steps
  eval_steps: null                 # evaluate once, at the end
  save_steps: 400                  # checkpoint-N every 400 steps (resume with --resume)
  save_total_limit: 1              # keep only the newest checkpoint
  progress_bar: true               # tqdm progress bars (both stages)
  cpu_threads: 1                   # one torch thread per process: 2 spinning OpenMP threads crawl on shared cores
  processes: auto                  # one process per core, each step's batch split over them (same results)

tracking:                          # experiment trackers (metrics.jsonl is always written)
  report_to: [tensorboard]         # tensorboard event files under OUTPUT_DIR/logs ([wandb] also works)
  project: cleanmap_tiny           # tracker project name
  run_name: null                   # tracker run name (wandb)
  wandb_mode: offline              # used only with wandb; WANDB_MODE in the environment wins
