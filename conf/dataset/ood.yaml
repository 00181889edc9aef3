# Out-of-distribution dataset: goals from the left half of the annulus only (x < 0).
name: ood
goal_region: left
n_episodes: 50000
max_steps: 150
