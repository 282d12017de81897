# The paper's DQN given the best agent's chance on RS-125 setting 1 (PCT's rule, `stack`, yaw,
# one box visible): the candidate-set PPO agent's candidates (`grid`: every feasible position,
# both yaw orientations, the core's exact mask), its training length (600k steps) and its
# evaluation (2,000 unseen sequences). The network and the loss are dqn_multi.yaml's (the
# paper's (observed, believed-after-placement) heightmap pair with the box and position inputs,
# Double DQN, 3-step targets), without the next box: BPP-1, as the PPO agent.
# Train: ./bpp train --config <this> --out training/dqn_rs125_grid
env:
  dataset: rs125
  grid: [10, 10]
  height: 10
  stability: stack
  orientations: yaw
  lookahead: 0
  candidates: grid
  max_candidates: null
  sequence_length: 150
  train_files: 100000
  train_seed: 0
network:
  inputs: multi
  box_dims: true
  position: true
  next_boxes: 0
  pool: 2
  hidden: [800, 400, 200]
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
  checkpoint_every_s: 300
  log_every_episodes: 20
  rolling_window: 200
  torch_threads: 1
