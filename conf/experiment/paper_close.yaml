# @package _global_
# The paper's close view (20 cm), sigma-delta ArmNet, fixed 5-frame sequences (paper: 78.2% centred, 4.45 cm).
# Run alone: python train.py +experiment=paper_close ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: sigma_delta
  - override /seq: fixed
  - override /env: close

train:
  frames: 60000
