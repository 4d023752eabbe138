# @package _global_
# A second scene: the far experiment (sigma-delta, fixed 5 frames) on a real photo that
# matplotlib ships, with the annotation in armnet_rl/scenes/grace_hopper.yaml.
# Run alone: python train.py +experiment=photo_far ; all rows: python -m armnet_rl.lab.experiments paper
defaults:
  - override /model: sigma_delta
  - override /seq: fixed
  - override /env: far

env:
  scene:
    image: pkg://matplotlib/mpl-data/sample_data/grace_hopper.jpg
    annotation: pkg://armnet_rl/scenes/grace_hopper.yaml

train:
  frames: 40000
