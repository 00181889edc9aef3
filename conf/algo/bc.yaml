# Behaviour cloning: negative log-likelihood of the dataset actions (torchrl BCLoss).
defaults:
  - bc_schema
  - _self_

name: bc
hidden_sizes: [256, 256]
lr_actor: 1.0e-4
total_steps: 60000
batch_size: 256
