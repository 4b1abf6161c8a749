# Eight GPUs on one node with DistributedDataParallel (the paper's 8x RTX 3090 setup).
# Run: accelerate launch --config_file recipes/accelerate/ddp_8gpu.yaml -m cleanmap_train.train \
#        --config recipes/paper_eva_g_llama2_7b_lora.yaml --data DATASET_DIR
compute_environment: LOCAL_MACHINE   # not a cloud launcher
distributed_type: MULTI_GPU          # DDP: every GPU holds the whole model, gradients are all-reduced
num_machines: 1                      # one node (raise it and set main_process_ip for multi-node)
machine_rank: 0                      # this node's rank
num_processes: 8                     # one process per GPU
gpu_ids: all                         # use every visible GPU
mixed_precision: bf16                # autocast dtype (the recipe's run.mixed_precision must agree)
main_training_function: main         # unused with -m; accelerate requires the key in some versions
rdzv_backend: static                 # rendezvous for a single node
same_network: true                   # nodes share a network
use_cpu: false                       # run on the GPUs
