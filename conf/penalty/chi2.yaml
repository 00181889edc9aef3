# P/alpha_t = sqrt(min(rho_max, c/N)) std_batch V(s'). Value units.
defaults:
  - chi2_schema
  - _self_

name: chi2
alpha_0: 1.0
c: 0.1
rho_max: 1.0
