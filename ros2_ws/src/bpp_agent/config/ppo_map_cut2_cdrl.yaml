# CUT-2 (AAAI 2021: 10x10x10 cut into items with edges 2..5, an item arriving only after
# everything it rests on) under CDRL's own feasibility rule (`cdrl`), no rotation, one visible
# item: the setting of CDRL's published 66.9 % (65.65 % for its pretrained model on its own
# test set). The paper's hole term in the training reward (b2 = 1), which trained a better
# CUT-2 actor than the volume reward alone (docs/ppo.md).
# Train: ./bpp train --config <this> --out out/ppo/cut2_cdrl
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
  reward_betas: [1.0, 1.0, 0.0, 0.0]
network:
  channels: [64, 64, 64, 64]
  value_hidden: 256
  next_boxes: 0
train:
  seed: 1
  total_steps: 3000000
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
