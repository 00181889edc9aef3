# `make demo`: the main job at a small size (a few minutes on 2 CPU cores): small in_dist and
# ood datasets from the shipped behaviour checkpoint, BC, IQL and DiSA-IQL (count penalty)
# trained briefly, evaluated on 200 of the fixed goals, tables and figures in outputs/demo/.
defaults:
  - profile_schema
  - _self_

name: demo
experiment: demo
episodes: 1000
data_dir: outputs/demo/data
seeds: [0]
algos: [disa_iql, iql, bc]
results_dir: outputs/demo
logger: csv
studies:
  ablation: {seeds: [0]}
