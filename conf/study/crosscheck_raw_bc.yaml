# A snapshot of the d3rlpy cross-check (results/crosscheck/raw_bc/): the study with these options.
defaults:
  - crosscheck
  - _self_

name: crosscheck/raw_bc
seeds: [0, 1, 2]
algos: [bc]
