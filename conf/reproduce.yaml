# Every study of the project (docs/studies.md; docs/design.md sections 7 to 9):
#   python -m disa_iql.reproduce [profile=default|smoke|paper] [study=tables|ablation|...]
# `make reproduce-tables PROFILE=...`, `make ablate-penalties PROFILE=...`, ... call this.
# Steps: (1) build the profile's datasets that are missing (shipped behaviour checkpoint),
# (2) the study's own step (e.g. a calibration), (3) the missing runs as Hydra multiruns of the
# training app into runs_dir (runs found in runs_dir or read_runs are reused, killed ones
# resume), (4) the report in ${profile.results_dir}/<study name>/. dry_run=true: the plan only.
defaults:
  - reproduce_schema
  - profile: default
  - study: tables
  - override hydra/job_logging: stdout  # no log file in the launch directory
  - _self_
# Every field's default is in disa_iql/reproduce/config.py (ReproduceConfig) and, for a
# study's options, in its spec (disa_iql/study/specs/<name>.py).

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    name: reproduce
    chdir: false
