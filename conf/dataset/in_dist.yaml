# In-distribution dataset: goals from the full annulus (radius 0.3-0.8 m).
name: in_dist
goal_region: full
n_episodes: 50000
max_steps: 150
