# @package _global_
# Varying distance (the paper's title claim): one sigma-delta policy (fixed 5 frames) trained
# with a view of 20 to 40 cm drawn per episode, evaluated on the grid at 20, 30 and 40 cm.
# Run alone: python train.py +experiment=varying ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: sigma_delta
  - override /seq: fixed
  - override /env: varying

eval:
  views_cm: [20, 30, 40]

train:
  frames: 60000
