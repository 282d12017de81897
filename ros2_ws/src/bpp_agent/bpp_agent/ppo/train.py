"""PPO over the position map (CleanRL's ppo.py with invalid-action masking), read top to bottom.

Build the vector env and the actor-critic; then loop over rollouts: every env takes
`num_steps` masked samples from the policy, the returns are estimated with GAE, and the
network takes `update_epochs` passes of clipped-surrogate minibatch steps over the rollout.
Every finished episode is a row in train.csv; the policy (latest.pt, best.pt, and a copy in
snapshots/) and the full state (state.pt, for resume) are saved every `checkpoint_every_s`
seconds and at the end.
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from bpp_agent.ppo.checkpoint import build_network, save_policy
from bpp_agent.ppo.config import PPOConfig, save_config
from bpp_agent.ppo.observation import PositionMapObservation
from bpp_agent.training_run import GracefulStop, open_log, save_atomic, seed_everything

LOG_FIELDS = ('global_step', 'episode', 'wall_s', 'utilization', 'items',
              'rolling_utilization', 'loss', 'entropy', 'approx_kl')


def _make_env_fn(config: PPOConfig, index: int) -> Callable[[], gym.Env]:
    def thunk() -> gym.Env:
        from bpp_agent.dqn.observation import DatasetEpisodes
        from bpp_agent.dqn.train import make_packing_env, make_sequence_factory

        env = DatasetEpisodes(make_packing_env(config), make_sequence_factory(config),
                              config.env.train_files, offset=index,
                              stride=config.train.num_envs)
        return PositionMapObservation(env, config.network.next_boxes)
    return thunk


def make_vector_env(config: PPOConfig) -> gym.vector.VectorEnv:
    fns = [_make_env_fn(config, i) for i in range(config.train.num_envs)]
    mode = gym.vector.AutoresetMode.SAME_STEP
    if config.train.async_envs and config.train.num_envs > 1:
        return gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode, context='spawn')
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


def gae(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, next_value: np.ndarray,
        gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimates and returns for a (T, N) rollout. dones[t] is True
    when step t ended its episode (SAME_STEP autoreset: obs t+1 starts a new one)."""
    steps = len(rewards)
    advantages = np.zeros_like(rewards)
    last = np.zeros_like(next_value)
    for t in reversed(range(steps)):
        nxt = next_value if t == steps - 1 else values[t + 1]
        live = 1.0 - dones[t]
        delta = rewards[t] + gamma * nxt * live - values[t]
        last = delta + gamma * lam * live * last
        advantages[t] = last
    return advantages, advantages + values


def train(config: PPOConfig, out_dir: str | Path, resume: bool = False,
          progress: bool = True, max_wall_s: float | None = None) -> dict[str, Any]:
    """Run PPO for config.train.total_steps environment steps; returns the final figures."""
    t = config.train
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(t.torch_threads)
    seed_everything(t.seed)

    envs = make_vector_env(config)
    n_orientations = envs.single_action_space.n // (config.env.grid[0] * config.env.grid[1])
    net = build_network(config, n_orientations)
    optimizer = torch.optim.Adam(net.parameters(), lr=t.learning_rate, eps=1e-5)
    global_step, episodes, wall_before, updates = 0, 0, 0.0, 0
    recent: deque[float] = deque(maxlen=t.rolling_window)
    state_path = out / 'state.pt'
    if resume:
        if not state_path.is_file():
            raise FileNotFoundError(f'cannot resume: {state_path} does not exist')
        saved = torch.load(state_path, weights_only=False)
        net.load_state_dict(saved['net'])
        optimizer.load_state_dict(saved['optimizer'])
        global_step, episodes, updates = saved['global_step'], saved['episodes'], saved['updates']
        wall_before = saved['wall_s']
        recent.extend(saved['recent'])
    save_config(config, out / 'config.yaml')

    log_file, log = open_log(out / 'train.csv', LOG_FIELDS, resume)
    best = {'rolling_utilization': -1.0}

    def save_all() -> None:
        wall = wall_before + time.perf_counter() - start
        rolling = float(np.mean(recent)) if recent else -1.0
        meta = {'global_step': global_step, 'episodes': episodes, 'wall_s': wall,
                'rolling_utilization': rolling}
        save_policy(out / 'latest.pt', config, net, meta)
        if t.snapshots:  # the policy as it was, for a greedy learning curve (bpp plot --greedy)
            (out / 'snapshots').mkdir(exist_ok=True)
            save_policy(out / 'snapshots' / f'step_{global_step:09d}.pt', config, net, meta)
        if len(recent) == recent.maxlen and rolling > best['rolling_utilization']:
            best['rolling_utilization'] = rolling
            save_policy(out / 'best.pt', config, net, meta)
        save_atomic({'net': net.state_dict(), 'optimizer': optimizer.state_dict(),
                     'global_step': global_step, 'episodes': episodes, 'updates': updates,
                     'wall_s': wall, 'recent': list(recent)}, state_path)
        log_file.flush()

    stop = GracefulStop().install()  # SIGTERM / SIGINT: finish the rollout, save, return
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=t.total_steps, initial=global_step, unit='box', dynamic_ncols=True)

    n, steps = t.num_envs, t.num_steps
    obs_shape = envs.single_observation_space['state'].shape
    n_actions = envs.single_action_space.n
    buf_state = np.zeros((steps, n, *obs_shape), np.float32)
    buf_mask = np.zeros((steps, n, n_actions), bool)
    buf_action = np.zeros((steps, n), np.int64)
    buf_logp = np.zeros((steps, n), np.float32)
    buf_value = np.zeros((steps, n), np.float32)
    buf_reward = np.zeros((steps, n), np.float32)
    buf_done = np.zeros((steps, n), np.float32)
    total_updates = max(1, t.total_steps // (n * steps))
    batch = n * steps
    minibatch = batch // t.num_minibatches
    loss_v, entropy_v, kl_v = float('nan'), float('nan'), float('nan')

    obs, _ = envs.reset(seed=t.seed + episodes)
    start = last_save = time.perf_counter()
    try:
        while global_step < t.total_steps:
            if t.anneal_lr:
                frac = max(0.0, 1.0 - updates / total_updates)
                optimizer.param_groups[0]['lr'] = frac * t.learning_rate
            for step in range(steps):
                buf_state[step] = obs['state']
                buf_mask[step] = obs['mask'].astype(bool)
                with torch.no_grad():
                    action, logp, _, value = net.act(torch.from_numpy(buf_state[step]),
                                                     torch.from_numpy(buf_mask[step]))
                buf_action[step], buf_logp[step] = action.numpy(), logp.numpy()
                buf_value[step] = value.numpy()
                obs, reward, terminated, truncated, infos = envs.step(action.numpy())
                done = terminated | truncated
                buf_reward[step] = t.reward_scale * reward
                buf_done[step] = done
                global_step += n
                for i in np.flatnonzero(done):
                    utilization = float(infos['final_info']['utilization'][i])
                    items = int(infos['final_info']['box_index'][i])
                    episodes += 1
                    recent.append(utilization)
                    log.writerow([global_step, episodes,
                                  f'{wall_before + time.perf_counter() - start:.1f}',
                                  f'{utilization:.4f}', items, f'{np.mean(recent):.4f}',
                                  f'{loss_v:.5f}', f'{entropy_v:.4f}', f'{kl_v:.5f}'])
            with torch.no_grad():
                _, next_value = net(torch.from_numpy(obs['state']),
                                    torch.from_numpy(obs['mask'].astype(bool)))
            advantages, returns = gae(buf_reward, buf_value, buf_done, next_value.numpy(),
                                      t.gamma, t.gae_lambda)

            b_state = torch.from_numpy(buf_state.reshape(batch, *obs_shape))
            b_mask = torch.from_numpy(buf_mask.reshape(batch, n_actions))
            b_action = torch.from_numpy(buf_action.reshape(batch))
            b_logp = torch.from_numpy(buf_logp.reshape(batch))
            b_adv = torch.from_numpy(advantages.reshape(batch))
            b_ret = torch.from_numpy(returns.reshape(batch))
            b_value = torch.from_numpy(buf_value.reshape(batch))
            order = np.arange(batch)
            for _ in range(t.update_epochs):
                np.random.shuffle(order)
                for lo in range(0, batch, minibatch):
                    idx = torch.from_numpy(order[lo:lo + minibatch])
                    _, new_logp, entropy, new_value = net.act(b_state[idx], b_mask[idx],
                                                              b_action[idx])
                    log_ratio = new_logp - b_logp[idx]
                    ratio = log_ratio.exp()
                    with torch.no_grad():
                        kl_v = float(((ratio - 1) - log_ratio).mean())
                    adv = b_adv[idx]
                    if t.norm_adv:
                        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                    pg_loss = torch.max(-adv * ratio,
                                        -adv * ratio.clamp(1 - t.clip_coef, 1 + t.clip_coef)
                                        ).mean()
                    v_clipped = b_value[idx] + (new_value - b_value[idx]).clamp(
                        -t.clip_coef, t.clip_coef)
                    v_loss = 0.5 * torch.max((new_value - b_ret[idx]) ** 2,
                                             (v_clipped - b_ret[idx]) ** 2).mean()
                    loss = pg_loss - t.ent_coef * entropy.mean() + t.vf_coef * v_loss
                    optimizer.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(net.parameters(), t.max_grad_norm)
                    optimizer.step()
                    loss_v, entropy_v = float(loss.detach()), float(entropy.mean().detach())
            updates += 1

            if bar is not None:
                bar.update(n * steps)
                bar.set_postfix(ep=episodes, util=f'{np.mean(recent) if recent else 0:.3f}',
                                ent=f'{entropy_v:.2f}', kl=f'{kl_v:.4f}', refresh=False)
            now = time.perf_counter()
            if now - last_save >= t.checkpoint_every_s:
                save_all()
                last_save = now
            if max_wall_s is not None and now - start >= max_wall_s:
                break
            if stop.requested:
                break
        save_all()
    finally:
        stop.restore()
        if bar is not None:
            bar.close()
        log_file.close()
        envs.close()
    return {'global_step': global_step, 'episodes': episodes,
            'rolling_utilization': float(np.mean(recent)) if recent else float('nan'),
            'wall_s': wall_before + time.perf_counter() - start}
