# The default profile of `make reproduce-tables` (about 2 h for the whole grid on a 2-core CPU):
# 20 000 gradient steps, periodic evaluation on the first 100 of the 500 fixed goals every
# 1 000 steps (training-reward curves), final evaluation on all 500 (the paper's protocol).
defaults:
  - experiment_schema
  - _self_

name: laptop
steps: 20000
eval_interval: 1000
progress: false
learning_rate: 3.0e-4  # 3x the paper's 1e-4 (BC, IQL, DiSA-IQL) for 3x fewer steps; CQL keeps its 3e-4
