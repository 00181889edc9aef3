# The paper's protocol: 50 000-episode datasets (those of `make datasets`), 60 000 gradient
# steps, 5 seeds, every periodic evaluation on all 500 goals. Days on a 2-core CPU (CQL runs at
# a few gradient steps per second there); meant for a GPU node or a cluster launcher.
defaults:
  - profile_schema
  - _self_

name: paper
experiment: paper
episodes: 50000
data_dir: data
seeds: [0, 1, 2, 3, 4]
algos: [cql, disa_iql, iql, bc]
results_dir: results/paper
