# dqn_multi.yaml with a convolutional trunk before the FC layers (network.conv [16, 32]: 3x3
# convolutions over the [observed, after] maps of each candidate, unpooled, the second one
# stride 2, so the FC layers get 32 x 5 x 5 = 800 inputs). Tests whether the paper's
# FC-on-pooled-maps, shared by every variant tried so far, is what holds the DQN at DBL's
# level. Everything else identical. Train: ./bpp train --config <this> --out out/dqn/conv
env:
  dataset: rs125
  grid: [10, 10]
  height: 10
  stability: stack
  orientations: yaw
  lookahead: 1
  candidates: corners
  max_candidates: null
  sequence_length: 150
  train_files: 5000
  train_seed: 0
network:
  inputs: multi
  box_dims: true
  position: true
  next_boxes: 1
  pool: 1
  conv: [16, 32]
  hidden: [800, 400, 200]
train:
  seed: 1
  total_steps: 200000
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
  checkpoint_every_s: 180
  log_every_episodes: 20
  rolling_window: 200
  torch_threads: 1
