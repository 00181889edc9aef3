# Out-of-distribution task (Table II): data from the left half only (x < 0), evaluated on the
# full annulus and per half (left = seen, right = unseen).
defaults:
  - task_schema
  - _self_

name: ood
dataset: ${data_dir}/ood
goal_region: left
per_half: true
