# The robot's mode: one frame per decision, the state carried through the whole episode (never
# reset inside it). The learner re-runs the last `window` frames of each transition from the zero
# state (a burn-in): exact for an episode's first `window` steps, an approximation after, whose
# gap eval.json reports as learner_gap.
mode: variable
max_len: null
window: 8
