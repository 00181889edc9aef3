# P/alpha_t = min(1, c/sqrt(N)) (V(s') - min_batch V(s')). Value units.
defaults:
  - tv_schema
  - _self_

name: tv
alpha_0: 1.0
c: 0.5
