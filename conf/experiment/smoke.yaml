# A check that the whole pipeline runs (about a minute on a CPU); not a result.
defaults:
  - experiment_schema
  - _self_

name: smoke
steps: 300
batch_size: 64
log_interval: 50
eval_interval: 150
eval_goals: 20
final_eval_goals: 50
checkpoint_interval: 100
