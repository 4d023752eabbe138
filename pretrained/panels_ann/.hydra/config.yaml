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
  near_starts: 0.25
  near_start_cm: null
  augment: light_band
  augment_share: 0.5
  actions: paper
  stop_action: false
  detour_cost: 1.0
  move_reward: sign
  scene:
    image: null
    annotation: null
    seed: 0
    style: decoys_wide
    panels:
    - decoys_wide-0:128
    pad_px: null
    px_per_cm: 20.0
model:
  kind: ann
  threshold: 0.5
  input_threshold: 0.00196078431372549
  input_levels: null
  learnable_threshold: false
  scale_grad: 1.5
  tau_grad: 1.0
  dense_activation: tanh
  quantize_weights: false
  netx_value_scale: 256.0
  motion_compensation: false
  local_norm_px: null
seq:
  mode: fixed
  frames: 5
  max_len: 5
  learner: window
  window: null
collector:
  frames_per_batch: 160
  init_random_frames: 1000
buffer:
  capacity: 100000
  storage: memory
  frame_reserve: 0.25
  batch_size: 32
  alpha: 0.0
  beta_start: 0.4
  beta_end: 1.0
loss:
  gamma: 0.95
  n_steps: 1
  double_dqn: false
  loss_function: smooth_l1
  target_update_period: 50
  synops_weight: 0.0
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
  validation_panels: []
  select_best: true
  ema_decay: 0.0
  avoid_revisits: false
  batch: 1024
  augment: none
  views_cm: []
  panels:
  - plain-8:11
  - hard-8:11
  gap_starts: 200
train:
  frames: 200000
  checkpoint_every_frames: 10000
  checkpoint_buffer: true
  keep_replay: false
  compile: false
logger: csv
seed: 0
device: cpu
resume: false
progress: false
