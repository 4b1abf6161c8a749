# Eight GPUs with DeepSpeed ZeRO stage 2 (optimizer states and gradients sharded). Needs the
# [deepspeed] extra: pip install 'cleanmap_train[deepspeed]'.
# Run: accelerate launch --config_file recipes/accelerate/deepspeed_zero2.yaml -m cleanmap_train.train \
#        --config recipes/paper_eva_g_llama2_7b_lora.yaml --data DATASET_DIR
# DeepSpeed saves its own checkpoint format inside checkpoint-N/ (the trained-only filter of
# cleanmap_train.train.checkpoint applies to plain DDP); checkpoint-N/model/ is the same.
compute_environment: LOCAL_MACHINE   # not a cloud launcher
distributed_type: DEEPSPEED          # DeepSpeed engine
deepspeed_config:                  # DeepSpeed plugin settings
  zero_stage: 2                      # shard optimizer states + gradients across GPUs
  gradient_accumulation_steps: 1     # must equal the recipe's run.gradient_accumulation_steps
  gradient_clipping: 1.0             # must equal the recipe's optim.max_grad_norm
  offload_optimizer_device: none     # keep AdamW states on the GPU ('cpu' to offload)
  offload_param_device: none         # ZeRO-2 does not partition parameters
  zero3_init_flag: false             # only meaningful for stage 3
num_machines: 1                      # one node
machine_rank: 0                      # this node's rank
num_processes: 8                     # one process per GPU
gpu_ids: all                         # use every visible GPU
mixed_precision: bf16                # DeepSpeed bf16 mode
rdzv_backend: static                 # rendezvous for a single node
same_network: true                   # nodes share a network
use_cpu: false                       # run on the GPUs
