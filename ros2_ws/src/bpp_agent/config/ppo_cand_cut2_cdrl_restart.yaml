# CUT-2 under CDRL's rule (`cdrl`), no rotation, one visible item: the shipped candidate-set
# agent (ppo_cand_cut2_cdrl.pt) trained on, a warm restart. The same problem, network and PPO
# settings as ppo_cand_cut2_cdrl.yaml, started from the shipped policy (train.init_from) at 0.2
# of that run's first learning rate, annealed to 0 over 300k steps, another seed. The cell
# agent's warm restart at 0.21 of its rate added 0.4 points; the RS-125 agent's at 0.4 lost 0.7.
# Train: nice -n 19 ./bpp train --config <this> --out training/ppo_cand_cut2_cdrl_restart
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
  seed: 2
  init_from: ros2_ws/src/bpp_agent/checkpoints/ppo_cand_cut2_cdrl.pt
  total_steps: 300000
  num_envs: 16
  async_envs: false
  num_steps: 64
  learning_rate: 0.00005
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
