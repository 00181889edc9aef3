# @package _global_
# The authors' released code (docs/design.md section 8; disa_iql/study/specs/attribution.py
# lists each switch and how to flip it alone), for every algorithm: their reward scaler,
# d3rlpy's MinMaxRewardScaler(-1, 1), i.e. (r + 1) / 2, and time limits stored as terminals.
# DiSA-IQL's own switches are in conf/protocol_algo/authors_disa_iql.yaml. Rows where the
# defaults already are the authors' choice: raw observations, the Normal-on-tanh(mu) policy
# with a state-independent log-std (gaussian_tanh_mean), deterministic MSE BC.
# Learning rate and steps come from the experiment (paper: 1e-4, 60 000; laptop: 3e-4, 20 000).
preprocess:
  reward: authors
  time_limit: terminal
