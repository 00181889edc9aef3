# D4RL `medium`: rollouts of the medium behaviour checkpoint `medium.checkpoint` (SAC + BER
# stopped at 40-70 % success; written by python -m disa_iql.behavior behavior=sac_ber_medium
# export_dir=checkpoints/behavior/medium) with SAC's own action sampling and no added noise
# (the `medium` node of datasets.yaml; `behavior` and `noise` are not used).
# Dataset name: <dataset.name>-medium.
name: medium
