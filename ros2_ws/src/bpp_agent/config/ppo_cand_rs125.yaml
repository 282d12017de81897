# RS-125 setting 1 with a candidate-set actor (PCT's layout over the core's candidates): the
# feasible placements of the `grid` generator (every position, both yaw orientations, the
# core's exact `stack` mask), each a token of features (position, oriented box, drop height and
# top, support, hole depth, side contacts, neighbour heights), the heightmap as 4 x 4 pooled
# context tokens, the current box as one token; a 2-layer transformer encoder over them and a
# pointer softmax over the candidates; the critic reads the pooled set. Only the current box is
# visible (BPP-1). Reward: the objective, 10 v_box / V per box, undiscounted (PCT's). PPO as
# the position-map run (ppo_map_rs125.yaml) otherwise.
# Train: ./bpp train --config <this> --out training/ppo_cand_rs125
algorithm: ppo
env:
  dataset: rs125
  grid: [10, 10]
  height: 10
  stability: stack
  orientations: yaw
  lookahead: 0
  candidates: grid
  sequence_length: 150
  train_files: 100000
  train_seed: 0
  reward_betas: [1.0, 0.0, 0.0, 0.0]
network:
  kind: candidates
  channels: [16, 32]       # the context trunk's 3x3 convs
  value_hidden: 128
  next_boxes: 0
  max_candidates: 200      # 2 x 10 x 10: every feasible position fits, no prefilter
  d_model: 64
  heads: 4
  layers: 2
  ff: 128
  context_pool: 4
  context_cells: 16
train:
  seed: 1
  # 3M at the start; 800k at the resume from 314k steps (the learning rate 0.90 of its start
  # there), so it anneals to 0 within reach; 600k at 435k (0.46 -> 0.27 of the start), so the
  # anneal ends within the session that runs it.
  total_steps: 600000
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
