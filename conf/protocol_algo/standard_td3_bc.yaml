# @package _global_
# TD3+BC's own preprocessing (Fujimoto and Gu 2021, section 5: every state feature
# standardised with the dataset's mean and std), under every protocol: its default, as
# `algo=td3_bc` selects this file (`${protocol}_${algo}`); preprocess.observation=raw on the
# command line still overrides it.
preprocess:
  observation: standardize
