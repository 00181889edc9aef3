# Offline training: python -m disa_iql.train [task=in_dist|ood] [algo=bc|cql|iql|disa_iql]
#   [penalty=count|tv|kl|chi2|wasserstein|none] [experiment=default|smoke|paper]
#   [logger=wandb_offline|wandb_online|csv] [seed=0] [device=auto|cpu|cuda]
# Restarting the same command resumes from the run directory's last checkpoint.
# Multirun (parallel, joblib): python -m disa_iql.train -m penalty=count,tv,kl seed=0,1,2
defaults:
  - train_schema
  - task: in_dist
  - algo: disa_iql
  - penalty: count
  - logger: wandb_offline
  - experiment: default
  - override hydra/launcher: parallel
  - _self_

data_dir: data  # task datasets: <data_dir>/in_dist, <data_dir>/ood
seed: 0
device: auto
threads: 1
resume: true

# one source of truth for the schedule: the experiment group
algo:
  total_steps: ${experiment.steps}
  batch_size: ${experiment.batch_size}

hydra:
  run:
    dir: runs/train/${dir_name:task.name,${task.name}}/${run_name:${algo.name},${penalty.name}}_seed${seed}
  sweep:
    dir: multirun/train/${dir_name:experiment.name,${experiment.name}}
    subdir: ${dir_name:task.name,${task.name}}/${run_name:${algo.name},${penalty.name}}_seed${seed}
  job:
    name: train
    chdir: false
  callbacks:
    summary:
      _target_: disa_iql.train.summary_callback.SummaryCallback
