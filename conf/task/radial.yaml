# Radial shift: data from goals at r in [0.3, 0.55] m, evaluated on the outer ring [0.55, 0.8] m
# (every evaluation goal unseen).
defaults:
  - task_schema
  - _self_

name: radial
dataset: ${data_dir}/radial
radius_range: [0.3, 0.55]
eval_radius_range: [0.55, 0.8]
