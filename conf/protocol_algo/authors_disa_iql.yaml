# @package _global_
# The authors' DiSA-IQL (RobustIQLImpl, docs/design.md section 8.1), on top of
# conf/protocol/authors.yaml:
# - penalty: their "KL" form alpha sqrt(2 / (N + 1)) with every N = 1, i.e. alpha itself
#   (the count penalty's kl_form and unit_counts);
# - alpha schedule: alpha_0 (1 - t / 1e6), whatever the number of steps;
# - actor weight exp(A / 3), an inverse temperature of 1/3 (their IQL's is 3);
# - V loss and actor on the online ensemble-mean Q (no target network), the Q loss on the
#   ensemble mean.
algo:
  penalty:
    kl_form: true
    unit_counts: true
  alpha_horizon: 1000000
  temperature: 0.3333333333333333
  q_estimate: mean_online
  qvalue_fit: ensemble_mean
