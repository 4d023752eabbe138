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
  augment: none
  actions: paper
  scene:
    image: null
    annotation: null
    seed: 0
    pad_px: null
    px_per_cm: null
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
  motion_compensation: false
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
  batch_size: 32
  alpha: 0.0
  beta_start: 0.4
  beta_end: 1.0
loss:
  gamma: 0.95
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
eval:
  starts: null
  every_frames: 10000
  periodic_starts: 256
  select_best: true
  batch: 1024
  augment: none
  views_cm: []
  gap_starts: 200
train:
  frames: 40000
  checkpoint_every_frames: 10000
  checkpoint_buffer: true
  compile: false
logger: csv
seed: 0
device: cpu
resume: false
progress: false
