algorithm: ppo
env:
  dataset: cut-2
  grid:
  - 10
  - 10
  height: 10
  stability: cdrl
  orientations: none
  lookahead: 0
  candidates: grid
  max_candidates: null
  sequence_length: 150
  train_files: 100000
  train_seed: 0
  placement_margin: 0.0
  reward_betas:
  - 1.0
  - 0.0
  - 0.0
  - 0.0
  robot_packable: false
network:
  channels:
  - 16
  - 32
  value_hidden: 128
  next_boxes: 0
  kind: candidates
  max_candidates: 100
  d_model: 64
  heads: 4
  layers: 2
  ff: 128
  context_pool: 4
  context_cells: 16
train:
  seed: 2
  total_steps: 300000
  num_envs: 16
  async_envs: false
  num_steps: 64
  learning_rate: 5.0e-05
  anneal_lr: true
  gamma: 1.0
  gae_lambda: 0.95
  num_minibatches: 4
  update_epochs: 4
  norm_adv: true
  clip_coef: 0.2
  ent_coef: 0.005
  vf_coef: 0.5
  max_grad_norm: 0.5
  reward_scale: 10.0
  checkpoint_every_s: 300.0
  snapshots: true
  rolling_window: 500
  torch_threads: 1
  init_from: ros2_ws/src/bpp_agent/checkpoints/ppo_cand_cut2_cdrl.pt
ray:
  workers: 2
  envs_per_worker: 8
