# As default, with every periodic evaluation on all 500 goals every 1 000 steps
# (training-reward curves of the paper's figures).
defaults:
  - experiment_schema
  - _self_

name: paper
eval_interval: 1000
eval_goals: 500
