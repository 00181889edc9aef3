# D4RL `medium-replay`: the episodes of the medium behaviour run's replay (the real transitions
# SAC collected until the medium checkpoint: medium.checkpoint/replay.json + replay/) whose goal
# lies in the dataset's region (dataset.goal_region, dataset.radius_range), all of them,
# renumbered. No rollout and no noise. dataset.n_episodes is ignored: the region decides how
# many episodes there are (metadata quality.note says so). Dataset name:
# <dataset.name>-medium-replay.
name: medium-replay
