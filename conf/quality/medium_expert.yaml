# D4RL `medium-expert`: dataset.n_episodes // 2 medium episodes (as quality=medium: the `medium`
# node of datasets.yaml), then the other n_episodes - n_episodes // 2 expert episodes (as
# quality=expert: the behaviour policy `behavior` and the noise `noise`), in one dataset,
# episode ids continuous. Dataset name: <dataset.name>-medium-expert.
name: medium-expert
