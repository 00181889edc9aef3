# P/alpha_t = sqrt(2 min(rho_max, c/N)) std_batch V(s'). Value units.
defaults:
  - kl_schema
  - _self_

name: kl
alpha_0: 1.0
c: 0.1
rho_max: 1.0
