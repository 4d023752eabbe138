# Default scenario: the paper's far view, sigma-delta ArmNet, fixed 5-frame sequences.
# The schema (types, all keys and their defaults) is armnet_rl/config.py.
defaults:
  - base_config
  - env: far
  - model: sigma_delta
  - seq: fixed
  - _self_

hydra:
  # The run's log (train.log in the run directory, and stderr): start or resume, each validation,
  # a stop by signal, the final result. stdout keeps the one result line.
  job_logging:
    handlers:
      console:
        stream: ext://sys.stderr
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
