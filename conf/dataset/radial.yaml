# A radial shift (issue 12): goals from the inner ring of the annulus only, r in [0.3, 0.55] m.
name: radial
goal_region: full
radius_range: [0.3, 0.55]
n_episodes: 50000
max_steps: 150
