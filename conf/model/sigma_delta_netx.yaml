# The deployable sigma-delta ArmNet: ReLU after dense 100 (as model=sigma_delta_relu) and
# quantisation-aware training: every forward pass uses the 8-bit weights (and biases) that the
# netx export writes, with a straight-through gradient, so the trained net is the exported one
# (armnet_rl.export.export_netx; armnet_rl.netx_sim reproduces its actions).
kind: sigma_delta
threshold: 0.5
dense_activation: relu
quantize_weights: true
