# @package _global_
# paper_far with the plain ArmNet.
# Run alone: python train.py +experiment=paper_far_ann ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: ann
  - override /seq: fixed
  - override /env: far

train:
  frames: 40000
