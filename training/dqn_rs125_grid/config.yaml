env:
  dataset: rs125
  grid:
  - 10
  - 10
  height: 10
  stability: stack
  orientations: yaw
  lookahead: 0
  candidates: grid
  max_candidates: null
  sequence_length: 150
  train_files: 100000
  train_seed: 0
  placement_margin: 0.0
  reward_betas:
  - 1.0
  - 1.0
  - 0.01
  - 0.1
  robot_packable: false
network:
  inputs: multi
  pool: 2
  hidden:
  - 800
  - 400
  - 200
  box_dims: true
  position: true
  next_boxes: 0
  conv: []
train:
  seed: 1
  total_steps: 600000
  num_envs: 2
  async_envs: false
  buffer_size: 100000
  batch_size: 64
  learning_rate: 0.00025
  gamma: 0.99
  n_step: 3
  double_dqn: true
  rho: 0.99
  terminal_reward: 1.0
  step_reward: 1.0
  huber_delta: 1.0
  max_grad_norm: 10.0
  start_epsilon: 1.0
  end_epsilon: 0.02
  exploration_fraction: 0.3
  learning_starts: 5000
  train_frequency: 4
  target_network_frequency: 2000
  tau: 1.0
  checkpoint_every_s: 300.0
  log_every_episodes: 20
  rolling_window: 200
  torch_threads: 1
