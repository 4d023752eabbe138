# Each decision sees the last 5 frames, from a zero state.
mode: fixed
frames: 5
