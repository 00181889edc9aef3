# DiSA-IQL: IQL plus the penalty selected in the `penalty` group (alpha_0 lives there).
defaults:
  - disa_iql_schema
  - _self_

name: disa_iql
hidden_sizes: [256, 256]
policy_head: gaussian_tanh_mean  # tanh_normal | gaussian_tanh_mean | deterministic
lr_actor: 1.0e-4
lr_qvalue: 1.0e-4
lr_value: 1.0e-4
gamma: 0.99
tau: 0.005
num_qvalue_nets: 2
loss_function: l2
expectile: 0.7
temperature: 3.0
total_steps: 60000
batch_size: 256
