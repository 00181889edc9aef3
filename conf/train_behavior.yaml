# Online behaviour policy: python -m disa_iql.behavior [behavior=sac_ber|sac] [seed=0] ...
defaults:
  - train_behavior_schema
  - behavior: sac_ber
  - _self_

seed: 0
threads: 1
device: cpu
# copy the best checkpoint here at the end (e.g. checkpoints/behavior); null = keep in run dir
export_dir: null
logger:
  wandb: offline
  project: disa-iql-behavior

hydra:
  run:
    dir: runs/behavior/${behavior.name}_seed${seed}
  job:
    chdir: false
