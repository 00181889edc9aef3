# The paper's tables and the penalty ablation (docs/design.md sections 7 and 9):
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
# Every field's default is in disa_iql/reproduce/config.py (ReproduceConfig).

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    name: reproduce
    chdir: false
