# The DQN for the simulated cell (bpp demo, the agent node): the real container, 1.2 x 0.8 x
# 0.8 m at 1 cm per cell (120 x 80 x 80), parcels of the metric cut set (edges 0.1-0.4 m),
# the agent node's defaults: the single-box centre-of-mass rule (what a heightmap from a
# depth image can judge), extreme-point candidates, yaw only, boxes planned 2 cm longer and
# wider than they are (placement_margin: the arm's clearance). The network is dqn_multi's
# (box extents, position, the next parcel; Double DQN, 3-step targets) with the maps pooled
# 4x4 (4 cm) before the 800-400-200 layers; the exact position is a separate input.
# Train: ./bpp train --config <this> --out out/dqn/metric
env:
  dataset: metric-cut
  grid: [120, 80]
  height: 80
  stability: com
  orientations: yaw
  lookahead: 1
  candidates: extreme
  max_candidates: 64
  sequence_length: 150
  train_files: 5000
  train_seed: 0
  placement_margin: 0.02
network:
  inputs: multi
  box_dims: true
  position: true
  next_boxes: 1
  pool: 4
  hidden: [800, 400, 200]
train:
  seed: 1
  total_steps: 300000
  num_envs: 2
  async_envs: false
  buffer_size: 30000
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
  learning_starts: 2000
  train_frequency: 4
  target_network_frequency: 2000
  tau: 1.0
  checkpoint_every_s: 600
  log_every_episodes: 10
  rolling_window: 100
  torch_threads: 1
