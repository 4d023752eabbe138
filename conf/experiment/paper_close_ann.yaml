# @package _global_
# paper_close with the plain ArmNet.
# Run alone: python train.py +experiment=paper_close_ann ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: ann
  - override /seq: fixed
  - override /env: close

train:
  frames: 60000
