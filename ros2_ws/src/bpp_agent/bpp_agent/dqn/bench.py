"""`bpp bench dqn`: decision time of the learnt policies per box (median, p95) at 10x10 (the
shipped DQN and position-map PPO checkpoints, RS-125 setting 1) and at 120x80 (a 1.2 x 0.8 m
container at 1 cm cells, metric-cut parcels, the shipped metric DQN), each on the problem its
checkpoint was trained for; an untrained network where none is shipped. The `ppo-cand` rows
time the candidate-set PPO network at 10x10 on RS-125 setting 1 (config/ppo_cand_rs125.yaml's,
untrained weights) and at 120x80 on the cell's problem (com, extreme points, 2 cm margin: the
shipped `ppo_cand_metric_cut.pt`, the demo's policy).
`env ms` is the core's step after the decision (placing the box, then the next box's
candidates and mask), which the agent pays too: with `grid` candidates that is every
position's stability check.
`cpu ms` is the decision's median thread CPU time, which other jobs on the cores change least.

Targets (issue 4): median <= 5 ms at 10x10, <= 30 ms at 120x80, on the 2-core CPU.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bpp_agent.dqn.checkpoint import build_network, default_checkpoint, save_policy
from bpp_agent.dqn.config import DQNConfig
from bpp_agent.dqn.policy import DQNPolicy
from bpp_agent.ppo.checkpoint import build_network as build_ppo_network
from bpp_agent.ppo.checkpoint import default_checkpoint as ppo_default_checkpoint
from bpp_agent.ppo.checkpoint import save_policy as save_ppo_policy
from bpp_agent.ppo.config import PPOConfig
from bpp_agent.ppo.policy import MapPolicy


def _decision_times(policy, dataset: str, seeds: range) -> dict:
    """Decision times on the problem the policy's checkpoint was trained for."""
    from bpp_agent.dqn.train import make_packing_env
    from bpp_sim.packing import datasets

    env = make_packing_env(policy.config)   # the env the checkpoint was trained in
    times, cpu_times, env_times, candidates = [], [], [], []
    for seed in seeds:
        seq = datasets.generate(dataset, seed=seed)
        obs, info = env.reset(options={'sequence': seq})
        done = not info['action_mask'].any()
        while not done:
            start, cpu = time.perf_counter(), time.thread_time()
            action, _ = policy.select(obs, info)
            times.append((time.perf_counter() - start) * 1e3)
            cpu_times.append((time.thread_time() - cpu) * 1e3)
            candidates.append(int(info['action_mask'].sum()))
            start = time.perf_counter()
            obs, _, done, truncated, info = env.step(action)
            env_times.append((time.perf_counter() - start) * 1e3)
            done = done or truncated
    return {'decisions': len(times), 'median_ms': float(np.median(times)),
            'p95_ms': float(np.percentile(times, 95)),
            'cpu_median_ms': float(np.median(cpu_times)),
            'candidates_mean': float(np.mean(candidates)),
            'env_median_ms': float(np.median(env_times))}


def _shipped_or_untrained(grid: tuple[int, int], height: int, folder: str,
                          **env: object) -> tuple[DQNPolicy, str]:
    """The shipped checkpoint for the grid, else an untrained paper-size network (the time
    does not depend on the weights)."""
    try:
        path = default_checkpoint(grid)
        return DQNPolicy(str(path)), f'shipped {path.name}'
    except FileNotFoundError:
        config = DQNConfig()
        config.env.grid, config.env.height = grid, height
        for key, value in env.items():
            setattr(config.env, key, value)
        path = Path(folder) / f'untrained_{grid[0]}x{grid[1]}.pt'
        save_policy(path, config, build_network(config))
        return DQNPolicy(str(path)), f'untrained paper network, pool {config.network.pool}'


def _ppo_shipped_or_untrained(folder: str) -> tuple[MapPolicy, str]:
    """The shipped 10x10 position-map checkpoint, else an untrained one of the default size."""
    try:
        path = ppo_default_checkpoint((10, 10))
        return MapPolicy(str(path)), f'shipped {path.name}'
    except FileNotFoundError:
        config = PPOConfig()
        path = Path(folder) / 'untrained_ppo_10x10.pt'
        save_ppo_policy(path, config, build_ppo_network(config, 2))
        return MapPolicy(str(path)), 'untrained position-map network'


def _candidate_policy(folder: str, grid: tuple[int, int], height: int, **env: object
                      ) -> tuple[MapPolicy, str]:
    """The candidate-set PPO actor of config/ppo_cand_rs125.yaml (its network section) with
    untrained weights (its time does not depend on them) on the given problem: at 10x10 RS-125
    setting 1, at 120x80 the cell's (metric cut, com, extreme points, 2 cm margin)."""
    config = PPOConfig()
    config.env.lookahead = 0
    n = config.network
    n.kind, n.channels, n.value_hidden, n.next_boxes = 'candidates', (16, 32), 128, 0
    config.env.grid, config.env.height = grid, height
    for key, value in env.items():
        setattr(config.env, key, value)
    path = Path(folder) / f'untrained_ppo_cand_{grid[0]}x{grid[1]}.pt'
    save_ppo_policy(path, config, build_ppo_network(config, 2))
    return MapPolicy(str(path)), 'untrained candidate-set network'


def bench(quick: bool = False) -> dict:
    torch.set_num_threads(1)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        small, small_label = _shipped_or_untrained((10, 10), 10, tmp)
        big, big_label = _shipped_or_untrained((120, 80), 80, tmp, stability='com')
        results['10x10'] = _decision_times(small, 'rs125', range(3 if quick else 50))
        results['10x10']['network'] = small_label
        ppo, ppo_label = _ppo_shipped_or_untrained(tmp)
        results['10x10 ppo'] = _decision_times(ppo, 'rs125', range(3 if quick else 50))
        results['10x10 ppo']['network'] = ppo_label
        cand, cand_label = _candidate_policy(tmp, (10, 10), 10)
        results['10x10 ppo-cand'] = _decision_times(cand, 'rs125', range(3 if quick else 50))
        results['10x10 ppo-cand']['network'] = cand_label
        results['120x80'] = _decision_times(big, 'metric-cut', range(1 if quick else 5))
        results['120x80']['network'] = big_label
        try:   # the cell's shipped candidate-set agent, what the demo runs
            path = ppo_default_checkpoint((120, 80))
            cand_big, cand_big_label = MapPolicy(str(path)), f'shipped {path.name}'
        except FileNotFoundError:
            cand_big, cand_big_label = _candidate_policy(
                tmp, (120, 80), 80, dataset='metric-cut', stability='com',
                candidates='extreme', placement_margin=0.02)
        results['120x80 ppo-cand'] = _decision_times(cand_big, 'metric-cut',
                                                     range(1 if quick else 5))
        results['120x80 ppo-cand']['network'] = cand_big_label
    print(f'{"grid":15s} {"decisions":>9s} {"cands":>6s} {"median ms":>10s} {"p95 ms":>8s} '
          f'{"cpu ms":>7s} {"env ms":>7s} {"target":>7s}  network')
    for grid, target in (('10x10', 5.0), ('10x10 ppo', 5.0), ('10x10 ppo-cand', 5.0),
                         ('120x80', 30.0), ('120x80 ppo-cand', 30.0)):
        r = results[grid]
        r['target_ms'] = target
        r['meets_target'] = r['median_ms'] <= target
        print(f'{grid:15s} {r["decisions"]:9d} {r["candidates_mean"]:6.1f} '
              f'{r["median_ms"]:10.2f} {r["p95_ms"]:8.2f} {r["cpu_median_ms"]:7.2f} '
              f'{r["env_median_ms"]:7.2f} '
              f'{target:7.1f}  {r["network"]}')
    return results
