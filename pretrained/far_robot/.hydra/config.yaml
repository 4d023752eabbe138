env:
  scenario: far
  num_envs: 16
  obs_size: 40
  grey: false
  step_cm: null
  success_radius_cm: null
  max_steps: null
  final_reward_scale: null
  success_reward: null
  near_starts: 0.0
  near_start_cm: null
  augment: faults
  augment_share: 0.5
  actions: paper
  stop_action: true
  detour_cost: 1.0
  scene:
    image: null
    annotation: null
    seed: 0
    style: plain
    panels: []
    pad_px: null
    px_per_cm: null
model:
  kind: sigma_delta
  threshold: 0.5
  input_threshold: 0.00196078431372549
  input_levels: null
  learnable_threshold: true
  scale_grad: 1.5
  tau_grad: 1.0
  dense_activation: tanh
  quantize_weights: false
  netx_value_scale: 256.0
  motion_compensation: true
seq:
  mode: variable
  frames: 5
  max_len: null
  learner: stored
  window: 8
collector:
  frames_per_batch: 160
  init_random_frames: 1000
buffer:
  capacity: 100000
  storage: memory
  frame_reserve: 0.25
  batch_size: 32
  alpha: 0.6
  beta_start: 0.4
  beta_end: 1.0
loss:
  gamma: 0.95
  n_steps: 1
  double_dqn: false
  loss_function: smooth_l1
  target_update_period: 50
  synops_weight: 0.25
optim:
  lr: 0.001
  lr_schedule: cosine
  weight_decay: 0.0
  frames_per_update: 10
  max_grad_norm: 10.0
exploration:
  eps_start: 1.0
  eps_end: 0.05
  annealing_frames: 20000
  random_stop: null
  coarse_frames: 0
eval:
  starts: null
  every_frames: 10000
  periodic_starts: 256
  select_best: true
  ema_decay: 0.0
  avoid_revisits: false
  batch: 1024
  augment: none
  views_cm: []
  panels: []
  gap_starts: 200
train:
  frames: 80000
  checkpoint_every_frames: 10000
  checkpoint_buffer: true
  keep_replay: false
  compile: false
logger: csv
seed: 0
device: cpu
resume: false
progress: false
