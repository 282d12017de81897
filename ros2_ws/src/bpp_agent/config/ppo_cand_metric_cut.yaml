# The cell's own problem with the candidate-set actor of ppo_cand_rs125.yaml: the default
# container (1.2 x 0.8 x 0.8 m at 1 cm: 120 x 80 x 80 cells), metric-cut parcels, the cell's
# rule (`com`), yaw, the agent node's 2 cm placement margin and its `extreme` candidates (the
# 64 with the lowest tops kept when more are feasible). One visible parcel. The 120 x 80 map is
# max-pooled to 16 cells a side before the context tokens. Reward: the objective, 10 v_box / V
# per box, undiscounted.
# Train: ./bpp train --config <this> --out training/ppo_cand_metric_cut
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
  # 3,000,000 until 1.53M steps, where the greedy figure had levelled off; shortened then so
  # the learning rate annealed to 0 by 2.2M (0.49 -> 0.30 of its start at the resume); then
  # 2.8M: a warm restart at 0.21 of the start, annealed to 0 again over 600k steps.
  total_steps: 2800000
  num_envs: 16
  async_envs: false
  num_steps: 64
  learning_rate: 0.00025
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
ray:  # bpp train --ray: rollout workers (Ray actors) x envs each = train.num_envs
  workers: 2
  envs_per_worker: 8
