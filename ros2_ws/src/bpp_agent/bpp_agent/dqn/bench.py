"""`bpp bench dqn`: decision time of the DQN policy per box (median, p95) at 10x10 (the
shipped checkpoint, RS-125 setting 1) and at 120x80 (a 1.2 x 0.8 m container at 1 cm cells,
metric-cut parcels; an untrained paper-size network: the time does not depend on weights).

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


def _decision_times(policy: DQNPolicy, dataset: str, seeds: range, stability: str) -> dict:
    from bpp_sim.packing import datasets
    from bpp_sim.packing.env import PackingConfig, StructuredPacking

    times, candidates = [], []
    for seed in seeds:
        seq = datasets.generate(dataset, seed=seed)
        env = StructuredPacking(PackingConfig(stability=stability, orientations='yaw',
                                              candidates='corners').for_sequence(seq))
        obs, info = env.reset(options={'sequence': seq})
        done = not info['action_mask'].any()
        while not done:
            start = time.perf_counter()
            action, _ = policy.select(obs, info)
            times.append((time.perf_counter() - start) * 1e3)
            candidates.append(int(info['action_mask'].sum()))
            obs, _, done, truncated, info = env.step(action)
            done = done or truncated
    return {'decisions': len(times), 'median_ms': float(np.median(times)),
            'p95_ms': float(np.percentile(times, 95)),
            'candidates_mean': float(np.mean(candidates))}


def bench(quick: bool = False) -> dict:
    torch.set_num_threads(1)
    results = {}
    try:
        small = DQNPolicy(str(default_checkpoint()))
        label = 'shipped checkpoint'
    except FileNotFoundError:
        small, label = None, 'untrained paper network (no shipped checkpoint)'
    with tempfile.TemporaryDirectory() as tmp:
        if small is None:
            path = Path(tmp) / 'small.pt'
            config = DQNConfig()
            save_policy(path, config, build_network(config))
            small = DQNPolicy(str(path))
        big_config = DQNConfig()
        big_config.env.grid, big_config.env.height = (120, 80), 80
        big_path = Path(tmp) / 'big.pt'
        save_policy(big_path, big_config, build_network(big_config))
        big = DQNPolicy(str(big_path))
        results['10x10'] = _decision_times(small, 'rs125', range(3 if quick else 50), 'stack')
        results['10x10']['network'] = label
        results['120x80'] = _decision_times(big, 'metric-cut', range(1 if quick else 5),
                                            'com')
        results['120x80']['network'] = 'untrained paper network, pool 2'
    print(f'{"grid":8s} {"decisions":>9s} {"cands":>6s} {"median ms":>10s} {"p95 ms":>8s} '
          f'{"target":>7s}  network')
    for grid, target in (('10x10', 5.0), ('120x80', 30.0)):
        r = results[grid]
        r['target_ms'] = target
        r['meets_target'] = r['median_ms'] <= target
        print(f'{grid:8s} {r["decisions"]:9d} {r["candidates_mean"]:6.1f} '
              f'{r["median_ms"]:10.2f} {r["p95_ms"]:8.2f} {target:7.1f}  {r["network"]}')
    return results
