# A snapshot of the d3rlpy cross-check (results/crosscheck/standardize/): the study with these options.
defaults:
  - crosscheck
  - _self_

name: crosscheck/standardize
observation: standardize
seeds: [0, 1, 2]
