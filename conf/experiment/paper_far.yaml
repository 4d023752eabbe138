# @package _global_
# The paper's far view (40 cm), sigma-delta ArmNet, fixed 5-frame sequences (paper: 99.5% centred, 1.6 cm).
# Run alone: python train.py +experiment=paper_far ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: sigma_delta
  - override /seq: fixed
  - override /env: far

train:
  frames: 40000
