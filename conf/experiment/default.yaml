# DESIGN.md 4.2 budget: 60 000 gradient steps of batch 256; periodic evaluation on the first
# 100 of the 500 fixed goals, final evaluation on all 500.
defaults:
  - experiment_schema
  - _self_

name: default
steps: 60000
batch_size: 256
log_interval: 100
eval_interval: 5000
eval_goals: 100
final_eval_goals: 500
eval_max_steps: 150
checkpoint_interval: 1000
progress: true
