# SLURM cluster: python -m fjtune sweep -m hydra/launcher=slurm ... submits one SLURM job per
# Hydra job. Needs the submitit launcher (pip install hydra-submitit-launcher); see
# docs/scaleout.md. One task per GPU: a job with several GPUs shards its samples over them
# (fjtune/sim/shard.py); several nodes per job need sweep.distributed=true.
defaults:
  - submitit_slurm
  - _self_

timeout_min: 120
nodes: 1
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 64
partition: null  # your cluster's GPU partition
account: null
setup:
  - export XLA_PYTHON_CLIENT_PREALLOCATE=false  # leave memory for the chunked batches to size
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
