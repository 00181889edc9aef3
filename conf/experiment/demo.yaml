# The demo's schedule (`make demo`): a few thousand steps at a larger step size; minutes on a CPU.
defaults:
  - experiment_schema
  - _self_

name: demo
steps: 3000
eval_interval: 500
eval_goals: 50
final_eval_goals: 200
progress: false
learning_rate: 1.0e-3
