# Eight GPUs with PyTorch FSDP (parameters, gradients and optimizer states sharded).
# Run: accelerate launch --config_file recipes/accelerate/fsdp.yaml -m cleanmap_train.train \
#        --config recipes/paper_eva_g_llama2_7b_lora.yaml --data DATASET_DIR \
#        model.overrides.llm.dtype=float32 model.overrides.vision.dtype=float32
# FSDP flattens the parameters of one wrapped unit into one tensor of one dtype, so the frozen
# base must share the trained LoRA's float32 (the overrides above); FULL_SHARD spreads it over
# the GPUs and bf16 autocast still runs the matmuls in bf16.
compute_environment: LOCAL_MACHINE   # not a cloud launcher
distributed_type: FSDP               # fully sharded data parallel
fsdp_config:                       # FSDP plugin settings
  fsdp_version: 1                                  # FSDP1 API (torch.distributed.fsdp)
  fsdp_auto_wrap_policy: TRANSFORMER_BASED_WRAP    # one FSDP unit per transformer block
  fsdp_transformer_layer_cls_to_wrap: LlamaDecoderLayer  # the LLaMA block class
  fsdp_sharding_strategy: FULL_SHARD               # shard parameters, gradients, optimizer states
  fsdp_state_dict_type: FULL_STATE_DICT            # gather a full state dict when saving
  fsdp_use_orig_params: true                       # required: frozen and trained parameters mix in a unit
  fsdp_offload_params: false                       # keep shards on the GPU
  fsdp_backward_prefetch: BACKWARD_PRE             # prefetch the next unit's parameters in backward
  fsdp_forward_prefetch: false                     # no forward prefetch
  fsdp_sync_module_states: true                    # broadcast rank 0's weights at start
  fsdp_cpu_ram_efficient_loading: false            # every rank loads the weights itself
num_machines: 1                      # one node
machine_rank: 0                      # this node's rank
num_processes: 8                     # one process per GPU
gpu_ids: all                         # use every visible GPU
mixed_precision: bf16                # autocast dtype
rdzv_backend: static                 # rendezvous for a single node
same_network: true                   # nodes share a network
use_cpu: false                       # run on the GPUs
