# The robot's mode: one frame per decision, the state carried through the whole episode (never
# reset inside it). The replay buffer keeps the policy's state with each transition, so the
# learner runs one frame from the very state the policy acted with (exact; 73 kB per transition,
# each state stored once in a state ring). seq.learner=window instead re-runs the last `window`
# frames from the zero state: less memory, exact only for an episode's first `window` steps.
mode: variable
max_len: null
learner: stored
window: 8
