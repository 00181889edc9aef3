# SAC + back-stepping experience replay (the paper's behaviour policy)
defaults:
  - behavior_schema
  - _self_

ber:
  enabled: true
