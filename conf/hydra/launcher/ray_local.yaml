# Ray (local cluster or `ray start` head node). Needs the optional plugin:
#   pip install -e ".[ray]"   (hydra-ray-launcher; not installed by default)
# python -m disa_iql.train -m hydra/launcher=ray_local seed=0,1,2
# Without the plugin, selecting this config fails with "Could not find 'hydra/launcher/ray'".
defaults:
  - ray

ray:
  init:
    address: null  # null: start a local Ray instance; "auto": join a running cluster
  remote:
    num_cpus: 1
    num_gpus: 0
