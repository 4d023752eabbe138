# submitit's local executor: the Slurm code path without a cluster (used by the tests).
defaults:
  - submitit_local
timeout_min: 60
cpus_per_task: 1
