# As default, with every periodic evaluation on all 500 goals every 1 000 steps
# (training-reward curves of the paper's figures).
defaults:
  - experiment_schema
  - _self_

name: paper
steps: 60000
batch_size: 256
log_interval: 100
eval_interval: 1000
eval_goals: 500
final_eval_goals: 500
eval_max_steps: 150
checkpoint_interval: 1000
progress: true
