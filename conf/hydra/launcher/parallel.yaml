# Parallel jobs on this machine (joblib). Each job trains with one torch thread would be
# fairer on 2 cores; set n_jobs to the cores you give the grid.
#   python train.py -m hydra/launcher=parallel model=ann,sigma_delta seq=fixed,variable
defaults:
  - joblib
n_jobs: 2
