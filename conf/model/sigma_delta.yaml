# Sigma-delta ArmNet (Lava-DL style); the paper's threshold.
kind: sigma_delta
threshold: 0.5
