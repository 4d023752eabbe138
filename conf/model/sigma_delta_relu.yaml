# Sigma-delta ArmNet with ReLU after dense 100 instead of the paper's TanH: every hidden
# activation is ReLU, the variant Lava-DL netx deploys (armnet_rl.export.export_netx).
kind: sigma_delta
threshold: 0.5
dense_activation: relu
