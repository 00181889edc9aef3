# Behaviour cloning (torchrl BCLoss): MSE with the deterministic head (d3rlpy's and the
# authors' BC), negative log-likelihood of the dataset actions with a probabilistic head.
defaults:
  - bc_schema
  - _self_

name: bc
hidden_sizes: [256, 256]
policy_head: deterministic  # tanh_normal | gaussian_tanh_mean | deterministic
lr_actor: 1.0e-4
total_steps: 60000
batch_size: 256
