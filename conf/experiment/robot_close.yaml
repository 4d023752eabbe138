# @package _global_
# The robot's mode in the close view (20 cm, 2 cm steps = 4 px of the 40 px frame, as far):
# one frame per decision, the state carried through the whole episode.
defaults:
  - override /model: sigma_delta
  - override /seq: robot
  - override /env: close

train:
  frames: 60000
