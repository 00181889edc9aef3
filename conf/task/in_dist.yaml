# In-distribution task (Table I): goals from the full annulus, evaluated on the full annulus.
defaults:
  - task_schema
  - _self_

name: in_dist
dataset: ${data_dir}/in_dist
