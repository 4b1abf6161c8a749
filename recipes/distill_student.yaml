# Distil an exported CleanMAP scorer (the teacher) into a deployable student (docs/deployment.md).
#
#   cleanmap train --config recipes/distill_student.yaml --data DATASET_DIR --output-dir runs/distill \
#     distill.teacher=TEACHER_EXPORT_DIR
#   cleanmap export --checkpoint runs/distill/final --out runs/distill/onnx --format onnx --quantize int8
#   cleanmap score --model runs/distill/onnx --images IMAGES --out scores.jsonl
#   python eval/distill_benchmark.py --teacher TEACHER_EXPORT_DIR --student runs/distill/onnx --data HELD_OUT
#
# The student keeps the teacher's eye: the teacher's frozen vision tower, copied from its directory
# and checked equal tensor by tensor, read at the same token grid; only a head that replaces the LLM
# learns (student_teacher_tower: the 16 tokens flattened into one hidden layer; head.layers=1 makes it
# a transformer). The tokens come from the training feature cache (the teacher's own entries are
# reused), and the teacher runs from them too, once per image, cached under distill.cache_dir. So a
# step costs a head's forward and backward, and the ONNX file is the tower up to that map + the head.
# More images agree better: distill.extra_data adds unlabeled image sets (other synthetic seeds,
# degraded copies of training-side photos; never held-out images) for the distillation terms.
#
# The earlier students, each a named alternative (measured side by side in docs/deployment.md):
#   model.architecture=student_efficientnet_lite0 model.init=pretrained data.feature_cache=false
#     (its own Lite0 from ImageNet weights, trained end to end on the images)
#   model.architecture=student_resnet10t_half model.init=random optim.lr=2.0e-3 data.feature_cache=false

kind: distill                      # the training loop builds a student + KD loss instead of the MLLM

distill:                           # the teacher, its cache and the loss (distill/config.py)
  teacher: runs/tiny_cpu/export    # exported scorer directory (cleanmap export); override on the command line
  kd_ratio: 1.0                    # loss = kd_ratio * T^2 * KL(teacher || student) + (1 - kd_ratio) * CE(labels); 1: the teacher's answers only (the labels pull away from them)
  temperature: 2.0                 # T of the softened teacher and student distributions
  clarity_logit_weight: 0.5        # + w * (clear_logit - logit(C_L_teacher))^2: the student's S_L = round(10 C_L) rounds like the teacher's
  cache_dir: null                  # teacher cache (null: OUTPUT_DIR/teacher_cache); share it across runs
  factors_set: null                # factors the student learns (null: the teacher's scoring_config.json)
  teacher_batch_size: null         # teacher images per forward while caching (null: its scoring config)
  teacher_dtype: auto              # dtype of the teacher while caching (auto: as exported)
  extra_data: []                   # unlabeled image sets (saved datasets) for the distillation terms; never held-out images

model:                             # the student: which architecture, how it starts
  architecture: student_teacher_tower  # cleanmap_train/distill/configs/*.json (or a path): the teacher's tower + a head
  init: pretrained                 # students with their own tower: ImageNet weights from the installed package (random: from the seed); tower: teacher copies the teacher's
  overrides: {}                    # student architecture keys, e.g. {head: {hidden: 512}}
  gradient_checkpointing: false    # timm set_grad_checkpointing on the tower (not needed at this size)

data:                              # the dataset and the labels of the CE term
  path: null                       # datasets save_to_disk directory; give --data DIR
  tasks: [all, lane_clarity]       # labels that enter the CE term where the dataset has them (factor keys, lane_clarity)
  train_split: train               # split used when the directory holds a DatasetDict
  eval_split: validation           # held-out split if present, else eval_fraction of the rows
  eval_fraction: 0.1               # rows held out when there is no validation split
  split_seed: 0                    # seed of the held-out split (the same split as the teacher's recipe)
  eval_max_rows: 200               # held-out rows per evaluation
  max_train_rows: null             # use every training row
  num_workers: 0                   # DataLoader workers (decoding is cheap at this size)
  feature_cache: true              # the tower's tokens read from DATA_DIR/tower_features (the teacher training's), computed once where missing
  feature_cache_dir: null          # null: DATA_DIR/tower_features

optim:                             # AdamW and the learning-rate schedule
  lr: 1.0e-3                       # the head (and an own tower fine-tuned end to end; 2.0e-3 for the random ablation)
  weight_decay: 0.01               # not applied to biases and norm weights
  betas: [0.9, 0.999]              # AdamW betas
  eps: 1.0e-8                      # AdamW epsilon
  schedule: cosine                 # cosine decay after warmup
  warmup_ratio: 0.05               # linear warmup over 5% of all optimizer steps
  max_grad_norm: 1.0               # gradient clipping

run:                               # length, batching, precision, logging, evaluation, checkpoints
  output_dir: runs/distill         # checkpoints, metrics.jsonl, teacher_cache.json, final/
  seed: 42                         # set before the student is created
  num_epochs: 30                   # the cached teacher makes every epoch cheap
  max_steps: null                  # null: num_epochs x steps per epoch
  batch_size: 64                   # images per step (one example per image: all heads at once)
  eval_batch_size: 64              # held-out images per forward
  gradient_accumulation_steps: 1   # effective batch = batch_size x processes x this
  mixed_precision: auto            # bf16/fp16 on a GPU that has it, fp32 on a CPU (the loss is always fp32)
  logging_steps: 20                # one metrics.jsonl line per 20 optimizer steps
  eval_steps: 200                  # held-out KL / MAE / DPCS SRCC vs the teacher every 200 steps and at the end
  save_steps: 500                  # checkpoint-N every 500 steps (resume reuses the teacher cache)
  save_total_limit: 2              # keep the newest 2 checkpoints
  progress_bar: true               # tqdm on the main process
  cpu_threads: null                # torch intra-op threads on a CPU (null: torch's default; 1 on shared cores)

tracking:                          # experiment trackers (metrics.jsonl is always written)
  report_to: []                    # [wandb] or [tensorboard] to log there too (metrics.jsonl always)
  project: cleanmap                # wandb project / tensorboard run group
  run_name: distill_student        # wandb run name
  wandb_mode: offline              # WANDB_MODE in the environment wins
