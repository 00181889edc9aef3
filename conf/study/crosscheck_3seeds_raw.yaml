# A snapshot of the d3rlpy cross-check (results/crosscheck/3seeds_raw/): the study with these options.
defaults:
  - crosscheck
  - _self_

name: crosscheck/3seeds_raw
seeds: [0, 1, 2]
