# P/alpha_t = c/sqrt(N) ||grad_s' V(s')||_2. Value units.
defaults:
  - wasserstein_schema
  - _self_

name: wasserstein
alpha_0: 1.0
c: 0.05
