# submitit's local executor (subprocesses on this machine, same interface as Slurm): a
# dry run of a cluster sweep. python -m disa_iql.train -m hydra/launcher=submitit ...
defaults:
  - submitit_local

timeout_min: 60
cpus_per_task: 1
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 4
nodes: 1
