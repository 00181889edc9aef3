# Out-of-distribution task (Table II): data from the left half only (x < 0), evaluated on the
# full annulus; its final evaluation scores the seen (left) and unseen (right) half apart.
defaults:
  - task_schema
  - _self_

name: ood
dataset: ${data_dir}/ood
goal_region: left
