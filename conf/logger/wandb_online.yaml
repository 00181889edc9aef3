# wandb online (needs `wandb login` and network) plus CSV.
defaults:
  - logger_schema
  - _self_

wandb: online
