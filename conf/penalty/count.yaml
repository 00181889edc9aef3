# P/alpha_t = min(ln N / N, ln|S|) (paper); log1p: min(ln(1+N)/N, ln|S|). Reward units.
defaults:
  - count_schema
  - _self_

name: count
alpha_0: 0.1
num_states: 1.0e6
log1p: false
