"""armnet_rl."""
