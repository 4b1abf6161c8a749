# Trains the tiny scoring model on a synthetic dataset on 2 CPU cores in minutes.
# Run:
#   cleanmap train --config recipes/tiny_cpu.yaml --data DATASET_DIR --output-dir runs/tiny_cpu
# after making the data with
#   cleanmap data synth --n 2000 --seed 0 --image-size 128 --num-proc 2 --out DATASET_DIR
# Not the paper's model: a random conv tower (timm lcnet_050, see cleanmap_train/model/configs/
# tiny_cpu.json) and a 4-layer random LLaMA of width 128. Because nothing here is pretrained, the
# recipe trains the tower and the LLM's embed_tokens / lm_head beside LoRA and the projector; the
# paper recipe trains only projector + LoRA. A random ViT (the `tiny` EVA02) learns little of
# blur, occlusion or visibility on a CPU in minutes, so the CPU recipe uses a conv tower.
# Measured on synthetic data (those 2,000 images at 128 px; an otherwise idle 2-core machine,
# 2026-12-13): 8 min 19 s wall in all, 2.59 steps/s, 41 examples/s, peak RSS 1.3 GiB; training
# loss 5.91 (step 10) -> 0.60 (step 1200); held-out (60 rows x 6 tasks) loss 0.56, mean absolute
# score error 1.63, lane-clarity accuracy 0.85. On 300 other images (seed 1), SRCC of E[S] with
# the labels: visibility 0.84, but blur 0.18, illumination 0.20, degradation 0.19, occlusion 0.32,
# whose errors exceed those of always answering the median label: in this budget the model learns
# lane visibility, not the severity factors (2,000 steps: 0.88 and 0.15-0.42). Synthetic results,
# not the paper's.

model:                             # which architecture, how it starts, what trains
  architecture: tiny_cpu           # random lcnet_050 tower at 128 px + tiny LLaMA + local tiny tokenizer
  init: random                     # explicit random init of tower and LLM from the seed
  overrides:                       # architecture keys changed for this recipe (nested)
    vision:                        # the vision tower
      frozen: false                # the random tower has nothing pretrained to keep: train it
    lora:                          # LoRA
      modules_to_save: [embed_tokens, lm_head]  # the random LLM's embeddings and head train in full
  gradient_checkpointing: false    # not needed at this size

data:                              # the dataset and the (row, task) examples drawn from it
  path: null                       # give --data DIR (a datasets save_to_disk directory)
  tasks: [clear_day, lane_clarity] # the paper's daytime factor set (5 prompts) + the C_L prompt
  task_repeats: {visibility: 2}    # visibility (S_L, the main DPCS term) drawn twice per row
  train_split: train               # split used when the directory holds a DatasetDict
  eval_split: validation           # held-out split if present, else eval_fraction of the rows
  eval_fraction: 0.1               # 10% of the rows held out (200 of 2,000)
  split_seed: 0                    # seed of the held-out split
  eval_max_rows: 60                # held-out rows evaluated at the end (x 6 tasks, x 11 answers)
  max_train_rows: null             # every training row
  num_workers: 0                   # decode in the training process (2 cores)

optim:                             # AdamW and the learning-rate schedule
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
  max_steps: 1200                  # optimizer steps (x batch 16 = 19,200 (row, task) examples, ~1.5 epochs)
  batch_size: 16                   # examples per step (more, smaller steps learn faster per CPU second)
  eval_batch_size: 16              # held-out examples per forward (each x 11 score answers)
  gradient_accumulation_steps: 1   # no accumulation
  mixed_precision: 'no'            # float32 on the CPU
  logging_steps: 10                # one metrics.jsonl line per 10 steps
  eval_steps: null                 # evaluate once, at the end
  save_steps: 400                  # checkpoint-N every 400 steps (resume with --resume)
  save_total_limit: 1              # keep only the newest checkpoint
  progress_bar: true               # tqdm progress bar
  cpu_threads: 1                   # one torch thread: on 2 shared cores, 2 OpenMP threads spin-wait and crawl

tracking:                          # experiment trackers (metrics.jsonl is always written)
  report_to: [tensorboard]         # tensorboard event files under OUTPUT_DIR/logs ([wandb] also works)
  project: cleanmap_tiny           # tracker project name
  run_name: null                   # tracker run name (wandb)
  wandb_mode: offline              # used only with wandb; WANDB_MODE in the environment wins
