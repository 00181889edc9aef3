# No penalty: DiSA-IQL reduces exactly to IQL.
defaults:
  - none_schema
  - _self_

name: none
alpha_0: 0.0
