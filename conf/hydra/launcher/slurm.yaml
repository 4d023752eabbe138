# A Slurm cluster through submitit: one job per grid point.
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=<yours> seed=0,1,2
defaults:
  - submitit_slurm
timeout_min: 120
cpus_per_task: 4
mem_gb: 16
nodes: 1
tasks_per_node: 1
