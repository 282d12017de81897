# The cell's candidate-set PPO agent (ppo_cand_metric_cut.yaml) trained on with the cell's
# robot-packable mask: every placement it is offered is one the UR10 reaches without a
# collision (the reachability map and the tool's descend against the heightmap; when none is
# left, the reachable region's extreme points), as the agent node offers them. It starts from
# the shipped policy (train.init_from) at 0.3 of that run's learning rate, annealed to 0.
# Train: ./bpp train --config <this> --out training/ppo_cand_metric_cut_packable
algorithm: ppo
env:
  dataset: metric-cut
  grid: [120, 80]
  height: 80
  stability: com
  orientations: yaw
  lookahead: 0
  candidates: extreme
  max_candidates: 64
  sequence_length: 150
  train_files: 5000
  train_seed: 0
  placement_margin: 0.02
  robot_packable: true
  reward_betas: [1.0, 0.0, 0.0, 0.0]
network:
  kind: candidates
  channels: [16, 32]
  value_hidden: 128
  next_boxes: 0
  max_candidates: 64
  d_model: 64
  heads: 4
  layers: 2
  ff: 128
  context_pool: 4
  context_cells: 16
train:
  seed: 1
  total_steps: 600000
  num_envs: 16
  async_envs: false
  num_steps: 64
  learning_rate: 0.000075
  anneal_lr: true
  gamma: 1.0
  gae_lambda: 0.95
  num_minibatches: 4
  update_epochs: 4
  clip_coef: 0.2
  ent_coef: 0.005
  vf_coef: 0.5
  max_grad_norm: 0.5
  reward_scale: 10.0
  checkpoint_every_s: 300
  rolling_window: 500
  torch_threads: 1
  init_from: ros2_ws/src/bpp_agent/checkpoints/ppo_cand_metric_cut.pt
ray:  # bpp train --ray: rollout workers (Ray actors) x envs each = train.num_envs
  workers: 2
  envs_per_worker: 8
