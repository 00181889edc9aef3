# Quarter-annulus shift: data from one 90 degree sector, evaluated on the full annulus and per
# sector (sector1_ = seen, the others unseen).
defaults:
  - task_schema
  - _self_

name: quarter
dataset: ${data_dir}/quarter
goal_region: quarter
per_sector: true
