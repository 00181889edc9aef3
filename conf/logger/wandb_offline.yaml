# wandb in offline mode (no account, no network; `wandb sync <run dir>/wandb/offline-*` later)
# plus CSV. CSV is always written.
defaults:
  - logger_schema
  - _self_

