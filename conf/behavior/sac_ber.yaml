# SAC + back-stepping experience replay (the paper's behaviour policy)
defaults:
  - behavior_schema
  - _self_

name: sac_ber
ber:
  enabled: true
