# One GPU.
# Run: accelerate launch --config_file recipes/accelerate/single_gpu.yaml -m cleanmap_train.train \
#        --config recipes/paper_eva_g_llama2_7b_lora.yaml --data DATASET_DIR
compute_environment: LOCAL_MACHINE   # not a cloud launcher
distributed_type: 'NO'               # a single process
num_machines: 1                      # one node
machine_rank: 0                      # this node's rank
num_processes: 1                     # one process
gpu_ids: '0'                         # the GPU to use
mixed_precision: bf16                # autocast dtype (the recipe's run.mixed_precision must agree)
use_cpu: false                       # run on the GPU
