# Default scenario: the paper's far view, sigma-delta ArmNet, fixed 5-frame sequences.
# The schema (types, all keys and their defaults) is armnet_rl/config.py.
defaults:
  - base_config
  - env: far
  - model: sigma_delta
  - seq: fixed
  - _self_

hydra:
  callbacks:
    failed_jobs:
      _target_: armnet_rl.cli.FailedJobs
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${model.kind}_${seq.mode}_${env.scenario}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${model.kind}_${seq.mode}_${env.scenario}_s${seed}
  job:
    chdir: false
