# A snapshot of the d3rlpy cross-check (results/crosscheck/5seeds_ood/): the study with these options.
defaults:
  - crosscheck
  - _self_

name: crosscheck/5seeds_ood
observation: standardize
tasks: [ood]
