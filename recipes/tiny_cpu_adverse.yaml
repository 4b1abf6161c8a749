# The tiny CPU recipe for the night and bad-weather factor sets: all 11 factor prompts + C_L.
# Run:
#   cleanmap data synth --n 4000 --seed 0 --image-size 128 --mix adverse --num-proc 2 --out DATASET_DIR
#   cleanmap train --config recipes/tiny_cpu_adverse.yaml --data DATASET_DIR --output-dir runs/tiny_cpu_adverse
# The same two stages and model as recipes/tiny_cpu.yaml (see its header for what was tried);
# the data are the generator's adverse mix (night, dusk, rain, snow, fog and sandstorm most
# often), and every factor prompt is trained, so the scorer can use the paper's night and
# bad_weather context subsets (docs/method.md, "Factor context subsets").
# Measured: docs/results.md, "Results of the demo of commit d9e5fd8 (random tower)", the adverse
# recipe's per-factor paragraph.
# Synthetic results, not the paper's.

model:                             # which architecture, how it starts, what trains
  architecture: tiny_cpu           # random lcnet_050 tower at 128 px + tiny LLaMA + local tiny tokenizer
  init: random                     # explicit random init of tower and LLM from the seed
  overrides:                       # architecture keys changed for this recipe (nested)
    vision:                        # the vision tower
      frozen: true                 # fixed in the prompt fine-tuning; the pretrain stage trains it first
    lora:                          # LoRA
      modules_to_save: [embed_tokens, lm_head]  # the random LLM's embeddings and head train in full
  gradient_checkpointing: false    # not needed at this size

data:                              # the dataset and the (row, task) examples drawn from it
  path: null                       # give --data DIR (a datasets save_to_disk directory)
  tasks: [all, lane_clarity]       # all 11 factor prompts (night and bad_weather sets) + the C_L prompt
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
  output_dir: runs/tiny_cpu_adverse # checkpoints, metrics.jsonl, final/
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
  cpu_threads: 1                   # one torch thread: on 2 shared cores, 2 OpenMP threads spin-wait and crawl

tracking:                          # experiment trackers (metrics.jsonl is always written)
  report_to: [tensorboard]         # tensorboard event files under OUTPUT_DIR/logs ([wandb] also works)
  project: cleanmap_tiny           # tracker project name
  run_name: null                   # tracker run name (wandb)
  wandb_mode: offline              # used only with wandb; WANDB_MODE in the environment wins
