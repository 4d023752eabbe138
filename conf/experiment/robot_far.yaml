# @package _global_
# The robot's mode in the far view: one frame per decision, the state carried through the whole
# episode (seq=robot). Add model.motion_compensation=true and loss.synops_weight=W for the sparse
# variants (python -m armnet_rl.lab.experiments sparsity runs them).
defaults:
  - override /model: sigma_delta
  - override /seq: robot
  - override /env: far

train:
  frames: 40000
