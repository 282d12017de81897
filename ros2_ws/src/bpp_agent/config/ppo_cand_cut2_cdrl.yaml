# CUT-2 (AAAI 2021: 10x10x10 cut into items with edges 2..5, an item arriving only after
# everything it rests on) under CDRL's own feasibility rule (`cdrl`), no rotation, one visible
# item: the setting of CDRL's published 66.9 % (65.65 % for its pretrained model on its own
# test set), with the candidate-set actor of ppo_cand_rs125.yaml: every feasible position of
# the `grid` generator under the core's exact `cdrl` mask, each a token of features, the
# heightmap as pooled context tokens, a transformer encoder and a pointer softmax over the
# candidates. Reward: the objective, 10 v_box / V per box, undiscounted.
# Train: ./bpp train --config <this> --out training/ppo_cand_cut2_cdrl
algorithm: ppo
env:
  dataset: cut-2
  grid: [10, 10]
  height: 10
  stability: cdrl
  orientations: none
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
  max_candidates: 100      # 10 x 10: every feasible position fits, no prefilter
  d_model: 64
  heads: 4
  layers: 2
  ff: 128
  context_pool: 4
  context_cells: 16
train:
  seed: 1
  # 3M at the start; 1M at the resume from 534k steps (the learning rate 0.82 of its start
  # there, 0.47 after the resume), so the anneal to 0 ends within the session that runs it.
  total_steps: 1000000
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
