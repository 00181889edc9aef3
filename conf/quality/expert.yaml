# D4RL `expert` (the default: the datasets as they were before qualities existed). Rollouts of
# the behaviour policy `behavior` (group behavior_source: the checkpoint at checkpoints/behavior,
# or the scripted controller), its deterministic action plus the exploration noise `noise`
# (std 0.1). Dataset name: <dataset.name>, e.g. data/ood.
name: expert
