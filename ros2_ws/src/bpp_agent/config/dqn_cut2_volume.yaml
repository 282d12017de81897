# dqn_cut2.yaml with dqn_multi_volume.yaml's reward: r_t = 10 x v_box / V only
# (env.reward_betas [1, 0, 0, 0]), no terminal reward, gamma 1, so Q(s, a) is 10 x the volume
# still to be packed. Trained on AAAI CUT-2 (no rotation), as dqn_cut2.yaml.
# Train: ./bpp train --config <this> --out out/dqn/cut2_volume
env:
  dataset: cut-2
  grid: [10, 10]
  height: 10
  stability: stack
  orientations: none
  lookahead: 1
  candidates: corners
  max_candidates: null
  sequence_length: 150
  train_files: 5000
  train_seed: 0
  reward_betas: [1.0, 0.0, 0.0, 0.0]  # volume only
network:
  inputs: multi
  box_dims: true
  position: true
  next_boxes: 1
  pool: 2
  hidden: [800, 400, 200]
train:
  seed: 1
  total_steps: 200000
  num_envs: 2
  async_envs: false
  buffer_size: 100000
  batch_size: 64
  learning_rate: 0.00025
  gamma: 1.0
  n_step: 3
  double_dqn: true
  rho: 0.99
  terminal_reward: 0.0
  step_reward: 10.0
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
