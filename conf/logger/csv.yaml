# CSV only (TorchRL CSVLogger + metrics.csv): the fastest, used by the tests.
defaults:
  - logger_schema
  - _self_

wandb: disabled
project: disa-iql
