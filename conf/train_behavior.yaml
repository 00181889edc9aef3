# Online behaviour policy: python -m disa_iql.behavior [behavior=sac_ber|sac] [seed=0] ...
defaults:
  - train_behavior_schema
  - behavior: sac_ber
  - _self_

# Every field's default is in disa_iql/behavior/config.py (BehaviorAppConfig).

hydra:
  run:
    dir: runs/behavior/${behavior.name}_seed${seed}
  job:
    chdir: false
