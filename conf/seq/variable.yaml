# One frame per decision; the state is carried from step to step and reset after max_len frames.
mode: variable
max_len: 5
