# The budget of docs/design.md section 5.5: 60 000 gradient steps of batch 256; periodic
# evaluation on the first 100 of the 500 fixed goals, final evaluation on all 500.
defaults:
  - experiment_schema
  - _self_

