# A harder shift than `ood` (issue 12): goals from one 90 degree sector of the annulus only
# (x < 0, y > 0; sector 1 of envs.goals.goal_sector).
name: quarter
goal_region: quarter
n_episodes: 50000
max_steps: 150
