# Offline datasets (docs/design.md section 4):
#   python -m disa_iql.data generate [dataset=in_dist|ood|quarter|radial]
#       [quality=expert|medium|medium_replay|medium_expert] ...
# One run writes one dataset to ${out_dir}/${dataset.name} (quality=expert, the default) or
# ${out_dir}/${dataset.name}-<quality> (e.g. data/ood-medium-replay); `make datasets` runs
# in_dist and ood, `make datasets-quality` the other qualities (Hydra multiruns). Without a
# trained behaviour checkpoint, use behavior_source=scripted (the scripted controller).
# dataset.name must be a plain directory name (no '/', no leading '.'). Expected errors print
# one line (`error: ...`, exit status 2); --debug or HYDRA_FULL_ERROR=1 shows the traceback.
defaults:
  - dataset: in_dist
  - behavior_source: checkpoint   # its options fill the `behavior` node
  # D4RL's dataset families (conf/quality/); optional, so that an unknown quality=<name> is
  # reported as one line by the app
  - optional quality: expert
  - _self_

out_dir: data
seed: 0
num_envs: 1024          # batched env slots; the data depends on (seed, num_envs)
chunk_transitions: 262144  # rows buffered in memory before a chunk is written
threads: 1              # torch intra-op threads (one is robust on a shared 2-core machine)
overwrite: false        # replace the dataset at the output path (only ever one of our datasets;
                        # anything else there is refused, never deleted)
progress: true
noise:                  # exploration noise of expert rollouts, normalised units ([-1, 1])
  std: 0.1              # Gaussian std
  epsilon: 0.0          # share of uniformly random actions
medium:                 # the medium source of quality=medium, medium_replay, medium_expert
  checkpoint: checkpoints/behavior/medium  # policy.pt + policy.json; replay.json + replay/
  deterministic: false  # false: actions sampled from the TanhNormal head; true: tanh(mean)
  noise:                # added to the medium rollouts, as `noise`
    std: 0.0
    epsilon: 0.0

hydra:
  run:
    dir: outputs/datasets/${dataset.name}_${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/datasets/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${dataset.name}_${hydra:runtime.choices.quality}  # e.g. ood_medium_replay
  job:
    name: datasets
    chdir: false
