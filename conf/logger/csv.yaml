# No wandb: only the plain metrics.csv / metrics.json (the fastest; used by the tests).
defaults:
  - logger_schema
  - _self_

wandb: disabled
