# SAC + BER stopped at a medium checkpoint (D4RL's `medium` and `medium-replay` sources):
#   python -m disa_iql.behavior behavior=sac_ber_medium export_dir=checkpoints/behavior/medium
# The first evaluation (every 5 000 env steps, 500 fixed goals) with success in [0.4, 0.7]
# saves the actor and every real transition collected so far, then training stops.
defaults:
  - behavior_schema
  - _self_

name: sac_ber_medium
total_env_steps: 100000
eval_every_env_steps: 5000
medium_band: [0.4, 0.7]
stop_at_medium: true
ber:
  enabled: true
