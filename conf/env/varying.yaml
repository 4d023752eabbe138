# Varying distance: each episode's view is drawn from 20 to 40 cm (1 cm apart, 25 to 50 cm from
# the panel); step, success radius and step limit scale with it. The scene is resampled to
# 40 px/cm so that each of the 21 views is a whole number of px per output px.
scenario: varying
scene:
  px_per_cm: 40
