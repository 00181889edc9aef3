# CQL with 10 sampled actions per state and source instead of the 50 of docs/design.md
# section 5.5: about 5x cheaper per gradient step on a CPU. Used by the laptop profile of
# `make reproduce-tables` only (its report lists the deviation); the run name stays `cql`.
defaults:
  - cql
  - _self_

num_random: 10
