# A check that the whole pipeline runs (a few minutes on a CPU); its numbers mean nothing.
defaults:
  - profile_schema
  - _self_

name: smoke
experiment: smoke
episodes: 40
data_dir: data/smoke
seeds: [0, 1]
stack_seeds: true   # as the default profile (and so the tests run the stacked grid end to end)
algos: [cql_fast, disa_iql, iql, bc]
results_dir: results/smoke
logger: csv
studies:
  ablation: {seeds: [0]}
train_overrides:
  - algo.hidden_sizes=[64,64]
  - experiment.steps=100
  - experiment.batch_size=32
  - experiment.log_interval=25
  - experiment.eval_interval=50
  - experiment.eval_goals=10
  - experiment.final_eval_goals=20
  - experiment.eval_max_steps=60
  - experiment.progress=false
