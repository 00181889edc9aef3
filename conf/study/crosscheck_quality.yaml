# The d3rlpy cross-check on the data-quality study's medium-replay data (results/crosscheck/quality/):
# BC, IQL and TD3+BC on ood-medium-replay and quarter-medium-replay, 3 seeds; the cross-check's
# other defaults (20 000 steps, lr 3e-4, batch 256: the default profile's schedule). Under
# profile=default our side is the quality study's runs of those cells (one config, one run).
defaults:
  - crosscheck
  - _self_

name: crosscheck/quality
algos: [bc, iql, td3_bc]
tasks: [ood, quarter]
quality: medium-replay
seeds: [0, 1, 2]
