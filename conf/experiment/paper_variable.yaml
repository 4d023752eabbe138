# @package _global_
# The far view with variable sequence length: one frame per decision, state carried (paper: 99.2%, 1.75 cm).
# Run alone: python train.py +experiment=paper_variable ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: sigma_delta
  - override /seq: variable
  - override /env: far

train:
  frames: 40000
