# Offline training: python -m disa_iql.train [task=in_dist|ood] [algo=bc|cql|iql|disa_iql|td3_bc]
#   [penalty=count|tv|kl|chi2|wasserstein|ensemble|none  (DiSA-IQL's, in algo.penalty)]
#   [experiment=default|smoke|paper] [protocol=standard|authors]
#   [logger=wandb_offline|wandb_online|csv] [seed=0] [device=auto|cpu|cuda]
# Restarting the same command resumes from the run directory's last checkpoint.
# Multirun (parallel, joblib): python -m disa_iql.train -m penalty=count,tv,kl seed=0,1,2
# Algorithms and penalties are dataclasses (disa_iql/algorithms/, disa_iql/penalties/); a
# penalised algorithm's default penalty is its config's (the `penalty: ${algo}` entry).
defaults:
  - train_schema
  - task: in_dist
  - algo: disa_iql
  - optional penalty: ${algo}
  - protocol: standard              # standard | authors (docs/design.md section 8)
  - optional protocol_algo: ${protocol}_${algo}   # an algorithm's own protocol switches (and TD3+BC's standardised observations)
  - logger: wandb_offline
  - experiment: default
  - override hydra/launcher: parallel
  - _self_


# one source of truth for the schedule: the experiment group
algo:
  total_steps: ${experiment.steps}

hydra:
  run:
    dir: runs/train/${dir_name:task.name,${task.name}}/${run_tag:${algo}}_seed${seed}
  sweep:
    dir: multirun/train/${dir_name:experiment.name,${experiment.name}}
    subdir: ${dir_name:task.name,${task.name}}/${run_tag:${algo}}_seed${seed}
  job:
    name: train
    chdir: false
  callbacks:
    summary:
      _target_: disa_iql.train.summary_callback.SummaryCallback
