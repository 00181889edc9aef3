# Laptop profile (default of `make reproduce-tables`): about 2 h on a 2-core CPU.
# Fewer episodes, steps and seeds than the paper; the evaluation protocol (500 fixed goals,
# deterministic policy, 150 steps) is the paper's. CQL samples 10 actions instead of 50.
defaults:
  - profile_schema
  - _self_

name: default
experiment: laptop
episodes: 10000
data_dir: data/default
seeds: [0, 1, 2]
stack_seeds: true   # each stackable algorithm's seeds in one job: 1.05-1.3x here in fp32 (BENCHMARKS.md)
algos: [cql_fast, disa_iql, iql, bc]   # longest jobs first: the parallel launcher ends sooner
studies:   # this profile's options of single studies (disa_iql/study/specs/<name>.py)
  ablation:
    scales: [0.03, 0.1, 0.3, 1, 3]   # the penalty-scale study of `make ablate-penalties`
  attribution:   # beyond the switches, DiSA-IQL under `authors` with the authors' update order
    extra: [["algo.update_order=sequential"]]
