# Conservative Q-learning (torchrl CQLLoss); DESIGN.md 4.2: weight 0.5, 50 sampled actions.
defaults:
  - cql_schema
  - _self_

name: cql
hidden_sizes: [256, 256]
policy_head: tanh_normal  # tanh_normal | gaussian_tanh_mean | deterministic
lr_actor: 3.0e-4
lr_qvalue: 3.0e-4
lr_alpha: 3.0e-4
gamma: 0.99
tau: 0.005
num_qvalue_nets: 2
loss_function: l2
min_q_weight: 0.5
num_random: 50
precision: bf16  # sampled-action Q evaluations: bf16 (AMX matmuls) or fp32
temperature: 1.0
alpha_init: 1.0
fixed_alpha: false
total_steps: 60000
batch_size: 256
