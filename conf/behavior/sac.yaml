# Plain SAC, same budget: the baseline of the BER learning-curve figure
defaults:
  - behavior_schema
  - _self_

name: sac
ber:
  enabled: false
