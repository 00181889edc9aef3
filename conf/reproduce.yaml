# The paper's tables and the penalty ablation (DESIGN.md 5):
#   python -m disa_iql.reproduce [profile=default|smoke|paper] [what=tables|ablation]
# `make reproduce-tables PROFILE=...` and `make ablate-penalties PROFILE=...` call this.
# Steps: (1) build the profile's datasets that are missing (shipped behaviour checkpoint),
# (2) one Hydra multirun of the training app over the grid (finished runs are reused, killed
# ones resume), (3) tables, figures and the report in ${profile.results_dir}.
defaults:
  - reproduce_schema
  - profile: default
  - override hydra/job_logging: stdout  # no log file in the launch directory
  - _self_

what: tables
runs_dir: multirun/train        # the grid's sweep dir is <runs_dir>/<profile.experiment>
behavior_checkpoint: null       # null: the checkpoint shipped in the repository
launcher: parallel              # hydra/launcher of the grid: parallel (joblib), slurm, ray_local, ...
n_jobs: -1                      # parallel (joblib) jobs; -1: one per CPU core
report_only: false              # skip steps 1 and 2: rebuild the report from finished runs
bootstrap_samples: 10000
trajectory_episodes: 12         # episodes per panel of the trajectory figure

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    name: reproduce
    chdir: false
