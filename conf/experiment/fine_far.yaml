# @package _global_
# Beyond the paper's accuracy: the far view with the fine action set (env.actions=fine: the four
# 4 cm moves plus four 1 cm moves; success within 0.75 cm), sigma-delta, fixed 5 frames.
# Run alone: python train.py +experiment=fine_far ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: sigma_delta
  - override /seq: fixed
  - override /env: far

env:
  actions: fine

train:
  frames: 40000
