"""PPO over the position map (CleanRL's ppo.py with invalid-action masking), read top to bottom.

Build the vector env (or, with `ray`, the Ray rollout workers of bpp_agent.ppo.ray_rollout,
each with its share of the same envs) and the actor-critic; then loop over rollouts: every env
takes `num_steps` masked samples from the policy, the returns are estimated with GAE, and the
network takes `update_epochs` passes of clipped-surrogate minibatch steps over the rollout.
Every finished episode is a row in train.csv; the policy (latest.pt, best.pt, and a copy in
snapshots/) and the full state (state.pt, for resume) are saved every `checkpoint_every_s`
seconds and at the end.
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from bpp_agent.ppo.candidate_observation import CandidateSetObservation
from bpp_agent.ppo.checkpoint import build_network, n_orientations, save_policy
from bpp_agent.ppo.config import PPOConfig, save_config
from bpp_agent.ppo.observation import PositionMapObservation
from bpp_agent.training_run import GracefulStop, open_log, save_atomic, seed_everything

LOG_FIELDS = ('global_step', 'episode', 'wall_s', 'utilization', 'items',
              'rolling_utilization', 'loss', 'entropy', 'approx_kl')


def make_observation(env: gym.Env, config: PPOConfig) -> gym.Wrapper:
    """The network's view of the packing env (network.kind): the position map or the
    candidate set."""
    n = config.network
    if n.kind == 'candidates':
        return CandidateSetObservation(env, n.max_candidates)
    return PositionMapObservation(env, n.next_boxes)


def _make_env_fn(config: PPOConfig, index: int) -> Callable[[], gym.Env]:
    def thunk() -> gym.Env:
        from bpp_agent.dqn.observation import DatasetEpisodes
        from bpp_agent.dqn.train import make_packing_env, make_sequence_factory

        env = DatasetEpisodes(make_packing_env(config), make_sequence_factory(config),
                              config.env.train_files, offset=index,
                              stride=config.train.num_envs)
        return make_observation(env, config)
    return thunk


def make_vector_env(config: PPOConfig, indices: Sequence[int] | None = None
                    ) -> gym.vector.VectorEnv:
    """The envs `indices` (default: all train.num_envs) of the run as one vector env; env i
    always takes training files i, i + num_envs, ... whoever steps it."""
    indices = range(config.train.num_envs) if indices is None else indices
    fns = [_make_env_fn(config, i) for i in indices]
    mode = gym.vector.AutoresetMode.SAME_STEP
    if config.train.async_envs and len(fns) > 1:
        return gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode, context='spawn')
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


class Rollout:
    """One rollout's arrays, (num_steps, envs, ...)."""

    def __init__(self, steps: int, n: int, obs_shape: tuple, n_actions: int) -> None:
        self.state = np.zeros((steps, n, *obs_shape), np.float32)
        self.mask = np.zeros((steps, n, n_actions), bool)
        self.action = np.zeros((steps, n), np.int64)
        self.logp = np.zeros((steps, n), np.float32)
        self.value = np.zeros((steps, n), np.float32)
        self.reward = np.zeros((steps, n), np.float32)
        self.done = np.zeros((steps, n), np.float32)

    ARRAYS = ('state', 'mask', 'action', 'logp', 'value', 'reward', 'done')


# on_episode(step, env, utilization, items): an episode of env ended at that step.
EpisodeCallback = Callable[[int, int, float, int], None]


class VectorCollector:
    """The vector-env path: the envs in this process, stepped with the given network. Also
    what each Ray rollout worker runs over its own envs (bpp_agent.ppo.ray_rollout)."""

    def __init__(self, config: PPOConfig, indices: Sequence[int] | None = None) -> None:
        self.config = config
        self.envs = make_vector_env(config, indices)
        self.n_envs = self.envs.num_envs
        self.n_actions = int(self.envs.single_action_space.n)
        self.obs_shape = tuple(self.envs.single_observation_space['state'].shape)
        self.obs: dict[str, np.ndarray] | None = None

    def reset(self, seed: int) -> None:
        self.obs, _ = self.envs.reset(seed=seed)

    def collect(self, net: nn.Module, buf: Rollout, on_episode: EpisodeCallback
                ) -> tuple[np.ndarray, np.ndarray]:
        """Fill buf with num_steps steps of every env; returns the next (state, mask)."""
        t = self.config.train
        obs = self.obs
        for step in range(len(buf.state)):
            buf.state[step] = obs['state']
            buf.mask[step] = obs['mask'].astype(bool)
            with torch.no_grad():
                action, logp, _, value = net.act(torch.from_numpy(buf.state[step]),
                                                 torch.from_numpy(buf.mask[step]))
            buf.action[step], buf.logp[step] = action.numpy(), logp.numpy()
            buf.value[step] = value.numpy()
            obs, reward, terminated, truncated, infos = self.envs.step(action.numpy())
            done = terminated | truncated
            buf.reward[step] = t.reward_scale * reward
            buf.done[step] = done
            for i in np.flatnonzero(done):
                on_episode(step, int(i), float(infos['final_info']['utilization'][i]),
                           int(infos['final_info']['box_index'][i]))
        self.obs = obs
        return obs['state'], obs['mask'].astype(bool)

    def close(self) -> None:
        self.envs.close()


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
          progress: bool = True, max_wall_s: float | None = None,
          ray: str | None = None) -> dict[str, Any]:
    """Run PPO for config.train.total_steps environment steps; returns the final figures.

    ray: None collects the rollouts with the vector env in this process; 'local' or an
    address (bpp_agent.ray_cluster) with config.ray's Ray actors. The update is the same."""
    import contextlib

    out = Path(out_dir)
    session = contextlib.nullcontext()
    if ray is not None:
        from bpp_agent.ray_cluster import ray_session
        config.validate_ray()
        session = ray_session(ray)
    out.mkdir(parents=True, exist_ok=True)
    with session:
        return _train(config, out, resume, progress, max_wall_s, ray is not None)


def _initial_weights(config: PPOConfig, path: str) -> dict:
    """The network weights of a policy file to start a run from (train.init_from);
    ValueError when its network is not this config's."""
    from bpp_agent.ppo.checkpoint import load_policy

    if not Path(path).is_file():
        raise FileNotFoundError(f'train.init_from {path}: no such policy file')
    net, trained, _ = load_policy(path)
    if trained.network != config.network:
        raise ValueError(f'train.init_from {path}: its network ({trained.network}) is not '
                         f'this config\'s ({config.network})')
    return net.state_dict()


def _train(config: PPOConfig, out: Path, resume: bool, progress: bool,
           max_wall_s: float | None, use_ray: bool) -> dict[str, Any]:
    t = config.train
    torch.set_num_threads(t.torch_threads)
    seed_everything(t.seed)

    if use_ray:
        from bpp_agent.ppo.ray_rollout import RayCollector
        envs: VectorCollector | Any = RayCollector(config)
    else:
        envs = VectorCollector(config)
    net = build_network(config, n_orientations(config))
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
    elif t.init_from:
        net.load_state_dict(_initial_weights(config, t.init_from))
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
    obs_shape, n_actions = envs.obs_shape, envs.n_actions
    buf = Rollout(steps, n, obs_shape, n_actions)
    total_updates = max(1, t.total_steps // (n * steps))
    batch = n * steps
    minibatch = batch // t.num_minibatches
    loss_v, entropy_v, kl_v = float('nan'), float('nan'), float('nan')

    def on_episode(step: int, _env: int, utilization: float, items: int) -> None:
        nonlocal episodes
        episodes += 1
        recent.append(utilization)
        log.writerow([global_step + (step + 1) * n, episodes,
                      f'{wall_before + time.perf_counter() - start:.1f}',
                      f'{utilization:.4f}', items, f'{np.mean(recent):.4f}',
                      f'{loss_v:.5f}', f'{entropy_v:.4f}', f'{kl_v:.5f}'])

    envs.reset(seed=t.seed + episodes)
    start = last_save = time.perf_counter()
    try:
        while global_step < t.total_steps:
            if t.anneal_lr:
                frac = max(0.0, 1.0 - updates / total_updates)
                optimizer.param_groups[0]['lr'] = frac * t.learning_rate
            try:
                next_state, next_mask = envs.collect(net, buf, on_episode)
            except Exception:
                # Ctrl-C reaches Ray's workers too: the rollout is lost, the run is saved.
                if stop.requested:
                    break
                raise
            global_step += n * steps
            with torch.no_grad():
                _, next_value = net(torch.from_numpy(next_state), torch.from_numpy(next_mask))
            buf_state, buf_mask, buf_action = buf.state, buf.mask, buf.action
            buf_logp, buf_value = buf.logp, buf.value
            advantages, returns = gae(buf.reward, buf_value, buf.done, next_value.numpy(),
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
