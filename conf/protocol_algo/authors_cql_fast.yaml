# @package _global_
# `algo=cql_fast` (10 sampled actions) under protocol=authors: the authors' CQL switches.
defaults:
  - authors_cql
