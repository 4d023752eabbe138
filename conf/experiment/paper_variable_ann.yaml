# @package _global_
# paper_variable with the plain ArmNet (one frame per decision).
# Run alone: python train.py +experiment=paper_variable_ann ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: ann
  - override /seq: variable
  - override /env: far

train:
  frames: 40000
