# A snapshot of the d3rlpy cross-check (results/crosscheck/raw_ood/): the study with these options.
defaults:
  - crosscheck
  - _self_

name: crosscheck/raw_ood
seeds: [0, 1, 2]
tasks: [ood]
