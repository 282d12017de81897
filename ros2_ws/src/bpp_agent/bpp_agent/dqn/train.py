"""Deep Q-learning for container packing (Algorithm 1 of the paper), CleanRL-style.

Read top to bottom: build the vector env and the networks, then loop over environment steps:
epsilon-greedy over the candidates of every env in one batched forward pass, step, keep each
env's episode until it ends, spread the terminal reward T = V_packed / V_container back with
rho, turn it into (n-step) transitions and insert them into the replay memory; every
`train_frequency` steps take a gradient step on a minibatch, every `target_network_frequency`
steps update the target network. Policy checkpoints and the full training state (for resume)
are written every `checkpoint_every_s` seconds; every finished episode is a row in train.csv.
"""

from __future__ import annotations

import copy
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from bpp_agent.dqn.checkpoint import build_network, save_policy
from bpp_agent.dqn.config import DQNConfig, save_config
from bpp_agent.dqn.learning import (gradient_step, linear_epsilon, n_step_returns,
                                    update_target)
from bpp_agent.dqn.observation import CandidateObservation, DatasetEpisodes
from bpp_agent.dqn.replay import ReplayMemory
from bpp_agent.training_run import GracefulStop, open_log, save_atomic, seed_everything

LOG_FIELDS = ('global_step', 'episode', 'wall_s', 'epsilon', 'utilization', 'items',
              'rolling_utilization', 'loss', 'q_mean')


def make_packing_env(config: DQNConfig) -> gym.Env:
    """One structured packing env for the config's problem (no dataset wrapper)."""
    from bpp_sim.packing.env import PackingConfig, StructuredPacking

    e = config.env
    return StructuredPacking(PackingConfig(
        container_size=(e.grid[0], e.grid[1], e.height), dataset=e.dataset,
        sequence_length=e.sequence_length, reward_betas=e.reward_betas, **e.planning()))


def make_sequence_factory(config: DQNConfig) -> Callable[[int], Any]:
    """file index -> the training sequence generated from seed train_seed + index."""
    from bpp_sim.packing import datasets

    e = config.env

    def make(index: int) -> Any:
        return datasets.generate(e.dataset, seed=e.train_seed + index, n=e.sequence_length)
    return make


def terminal_spread(rewards: np.ndarray, terminal: float, rho: float) -> np.ndarray:
    """The core's rule: T backpropagated through every step with discount rho."""
    from bpp_sim.packing.reward import spread_terminal_reward

    return np.asarray(spread_terminal_reward(rewards, terminal, rho), dtype=np.float32)


def _make_env_fn(config: DQNConfig, index: int) -> Callable[[], gym.Env]:
    def thunk() -> gym.Env:
        env = DatasetEpisodes(make_packing_env(config), make_sequence_factory(config),
                              config.env.train_files, offset=index,
                              stride=config.train.num_envs)
        return CandidateObservation(env)
    return thunk


def make_vector_env(config: DQNConfig) -> gym.vector.VectorEnv:
    fns = [_make_env_fn(config, i) for i in range(config.train.num_envs)]
    mode = gym.vector.AutoresetMode.SAME_STEP
    if config.train.async_envs and config.train.num_envs > 1:
        return gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode, context='spawn')
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


@dataclass
class Episode:
    """The steps of one env's running episode, kept until it ends."""

    heightmap: list = field(default_factory=list)
    rect: list = field(default_factory=list)
    next_boxes: list = field(default_factory=list)
    reward: list = field(default_factory=list)
    next_state: list = field(default_factory=list)  # (heightmap, rects, mask, next_boxes)


def insert_episode(replay: ReplayMemory, episode: Episode, utilization: float,
                   config: DQNConfig) -> None:
    """Spread T back (rho), form n-step returns, and store every transition of the episode."""
    t = config.train
    rewards = t.step_reward * np.asarray(episode.reward, np.float32)
    rewards = terminal_spread(rewards, t.terminal_reward * utilization, t.rho)
    returns, discounts, last = n_step_returns(rewards, t.gamma, t.n_step)
    for i in range(len(rewards)):
        next_hm, next_rects, next_mask, next_ahead = episode.next_state[last[i]]
        replay.add(episode.heightmap[i], episode.rect[i], episode.next_boxes[i],
                   returns[i], discounts[i], next_hm, next_rects, next_mask, next_ahead)


def select_actions(q_net: torch.nn.Module, obs: dict[str, np.ndarray], epsilon: float,
                   rng: np.random.Generator) -> np.ndarray:
    """Epsilon-greedy over each env's valid candidates; greedy ones in one forward pass."""
    mask = obs['mask'].astype(bool)
    with torch.no_grad():
        q = q_net(torch.from_numpy(obs['heightmap']), torch.from_numpy(obs['rects']),
                  torch.from_numpy(mask), torch.from_numpy(obs['next_boxes'])).numpy()
    actions = q.argmax(axis=1)
    for i in np.flatnonzero(rng.random(len(actions)) < epsilon):
        valid = np.flatnonzero(mask[i])
        if len(valid):
            actions[i] = rng.choice(valid)
    return actions


def train(config: DQNConfig, out_dir: str | Path, resume: bool = False,
          progress: bool = True, max_wall_s: float | None = None) -> dict[str, Any]:
    """Run Algorithm 1 for config.train.total_steps; returns the final figures.

    Writes into out_dir: config.yaml, train.csv (one row per episode), latest.pt (policy),
    state.pt (everything for `resume`).
    """
    t = config.train
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(t.torch_threads)
    seed_everything(t.seed)
    rng = np.random.default_rng(t.seed)

    q_net = build_network(config)
    target_net = copy.deepcopy(q_net)
    optimizer = torch.optim.Adam(q_net.parameters(), lr=t.learning_rate)
    envs = make_vector_env(config)
    max_candidates = envs.single_observation_space['mask'].shape[0]
    replay = ReplayMemory(t.buffer_size, tuple(config.env.grid), max_candidates,
                          config.env.lookahead, seed=t.seed)
    global_step, episodes, wall_before = 0, 0, 0.0
    recent: deque[float] = deque(maxlen=t.rolling_window)
    state_path = out / 'state.pt'
    if resume:
        if not state_path.is_file():
            raise FileNotFoundError(f'cannot resume: {state_path} does not exist')
        saved = torch.load(state_path, weights_only=False)
        q_net.load_state_dict(saved['q_net'])
        target_net.load_state_dict(saved['target_net'])
        optimizer.load_state_dict(saved['optimizer'])
        replay.load_state_dict(saved['replay'])
        global_step, episodes = saved['global_step'], saved['episodes']
        wall_before = saved['wall_s']
        recent.extend(saved['recent'])
        rng.bit_generator.state = saved['rng']
    save_config(config, out / 'config.yaml')

    log_file, log = open_log(out / 'train.csv', LOG_FIELDS, resume)
    best = {'rolling_utilization': -1.0}

    def save_all() -> None:
        wall = wall_before + time.perf_counter() - start
        rolling = float(np.mean(recent)) if recent else -1.0
        meta = {'global_step': global_step, 'episodes': episodes, 'wall_s': wall,
                'rolling_utilization': rolling}
        save_policy(out / 'latest.pt', config, q_net, meta)
        # best.pt: the policy at the best rolling utilization seen at a checkpoint (after
        # exploration has decayed, so a late collapse cannot lose a good policy).
        if global_step >= decay_steps and rolling > best['rolling_utilization']:
            best['rolling_utilization'] = rolling
            save_policy(out / 'best.pt', config, q_net, meta)
        save_atomic({'q_net': q_net.state_dict(), 'target_net': target_net.state_dict(),
                     'optimizer': optimizer.state_dict(), 'replay': replay.state_dict(),
                     'global_step': global_step, 'episodes': episodes, 'wall_s': wall,
                     'recent': list(recent), 'rng': rng.bit_generator.state}, state_path)
        log_file.flush()

    # SIGTERM / SIGINT (kill, Ctrl-C) finish the current step, save everything and return,
    # so a background run stopped by hand loses nothing since its last checkpoint.
    stop = GracefulStop().install()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=t.total_steps, initial=global_step, unit='box', dynamic_ncols=True)

    # Resume restarts the episodes in progress (their partial steps were never stored).
    obs, _ = envs.reset(seed=t.seed + episodes)
    running = [Episode() for _ in range(t.num_envs)]
    loss, q_mean = float('nan'), float('nan')
    decay_steps = int(t.exploration_fraction * t.total_steps)
    start = last_save = time.perf_counter()
    try:
        while global_step < t.total_steps:
            epsilon = linear_epsilon(global_step, t.start_epsilon, t.end_epsilon, decay_steps)
            actions = select_actions(q_net, obs, epsilon, rng)
            next_obs, rewards, terminated, truncated, infos = envs.step(actions)
            done = terminated | truncated
            for i in range(t.num_envs):
                ep = running[i]
                ep.heightmap.append(obs['heightmap'][i])
                ep.rect.append(obs['rects'][i, actions[i]])
                ep.next_boxes.append(obs['next_boxes'][i])
                ep.reward.append(float(rewards[i]))
                if done[i]:
                    # SAME_STEP autoreset: next_obs already belongs to the next episode.
                    final = infos['final_obs'][i]
                    info_i = infos['final_info']
                    utilization = float(info_i['utilization'][i])
                    ep.next_state.append((final['heightmap'], final['rects'], final['mask'],
                                          final['next_boxes']))
                    insert_episode(replay, ep, utilization, config)
                    episodes += 1
                    recent.append(utilization)
                    running[i] = Episode()
                    log.writerow([global_step, episodes,
                                  f'{wall_before + time.perf_counter() - start:.1f}',
                                  f'{epsilon:.4f}', f'{utilization:.4f}', len(ep.reward),
                                  f'{np.mean(recent):.4f}', f'{loss:.5f}', f'{q_mean:.4f}'])
                    if episodes % t.log_every_episodes == 0:
                        log_file.flush()  # so a background run can be watched
                else:
                    ep.next_state.append((next_obs['heightmap'][i], next_obs['rects'][i],
                                          next_obs['mask'][i], next_obs['next_boxes'][i]))
            obs = next_obs
            before = global_step
            global_step += t.num_envs

            if global_step >= t.learning_starts and len(replay) >= t.batch_size:
                for _ in range(global_step // t.train_frequency - before // t.train_frequency):
                    loss, q_mean = gradient_step(q_net, target_net, optimizer,
                                                 replay.sample(t.batch_size), t.double_dqn,
                                                 t.huber_delta, t.max_grad_norm)
            period = t.target_network_frequency
            if global_step // period != before // period:
                update_target(q_net, target_net, t.tau)

            if bar is not None:
                bar.update(global_step - before)
                if episodes and episodes % t.log_every_episodes == 0:
                    bar.set_postfix(ep=episodes, eps=f'{epsilon:.2f}', loss=f'{loss:.4f}',
                                    util=f'{np.mean(recent):.3f}', refresh=False)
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
            'loss': loss, 'wall_s': wall_before + time.perf_counter() - start}
