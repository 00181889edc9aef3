# Slurm cluster through submitit: python -m disa_iql.train -m hydra/launcher=slurm
#   hydra.launcher.partition=<partition> seed=0,1,2 ...
# Logs and submission scripts go to <sweep dir>/.submitit/. One GPU and 4 CPUs per job.
defaults:
  - submitit_slurm

timeout_min: 180
cpus_per_task: 4
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 16
nodes: 1
partition: null
array_parallelism: 64
