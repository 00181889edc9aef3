# @package _global_
# `algo=td3_bc` under protocol=authors: the authors' code has no TD3+BC, so their reward and
# time-limit choices (conf/protocol/authors.yaml) with TD3+BC's standardised observations.
defaults:
  - standard_td3_bc
