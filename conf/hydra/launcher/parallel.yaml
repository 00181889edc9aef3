# Local parallel multirun (default of `-m`): one process per job, joblib (loky backend).
# n_jobs: -1 uses every CPU core; each job uses `threads` torch threads (default 1).
defaults:
  - joblib

n_jobs: -1
