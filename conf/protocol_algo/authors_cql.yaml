# @package _global_
# The authors' CQL (d3rlpy's CQLImpl as Runs/CQL_Run.py configures it, docs/design.md
# section 8.2), on top of conf/protocol/authors.yaml (time limits as terminals):
# - rewards / 50 (their CQL script's own scaling, not the (r + 1) / 2 of their IQL scripts);
# - the max-Q backup: max_j min_i Q'_i(s', a_j) over the sampled actions, no entropy term;
# - the conservative term scaled by a Lagrange multiplier alpha' (from 1, threshold 0).
# Conservative weight 0.5, 50 sampled actions and SAC's temperature from 1 are the defaults.
preprocess:
  reward: authors_cql
algo:
  max_q_backup: true
  with_lagrange: true
  lagrange_threshold: 0.0
