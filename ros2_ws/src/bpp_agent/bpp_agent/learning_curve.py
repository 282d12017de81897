"""The greedy learning curve of a training run: every policy snapshot in RUN/snapshots/ packs
the same held-out sequences greedily, as `bpp eval` would, and the mean utilization is plotted
against the snapshot's wall time and step (training episodes sample from the policy and sit
below what the greedy policy packs). Results are cached in RUN/greedy.csv."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

FIELDS = ('snapshot', 'global_step', 'wall_s', 'sequences', 'seed_base', 'utilization')


def checkpoint_kind(path: str | Path) -> str:
    """'dqn' or 'ppo', from the checkpoint's format tag."""
    import torch

    from bpp_agent.dqn.checkpoint import FORMAT as DQN_FORMAT
    from bpp_agent.ppo.checkpoint import FORMAT as PPO_FORMAT

    data = torch.load(path, map_location='cpu', weights_only=False)
    fmt = data.get('format') if isinstance(data, dict) else None
    kinds = {DQN_FORMAT: 'dqn', PPO_FORMAT: 'ppo'}
    if fmt not in kinds:
        raise ValueError(f'{path} is not a bpp checkpoint (format {fmt!r})')
    return kinds[fmt]


def greedy_utilization(path: str | Path, seeds: range) -> tuple[float, dict]:
    """Mean utilization of a checkpoint's greedy policy on its own dataset's seeds, planned as
    it was trained (rule, rotations, candidates); and the checkpoint's meta."""
    from bpp_agent.policy import make_policy
    from bpp_agent.runner import pack_sequence
    from bpp_sim.packing import datasets
    from bpp_sim.packing.env import PackingConfig

    policy = make_policy(checkpoint_kind(path), checkpoint=str(path))
    e = policy.config.env
    train = range(e.train_seed, e.train_seed + e.train_files)
    if max(train.start, seeds.start) < min(train.stop, seeds.stop):
        raise ValueError(f'seeds {seeds.start}..{seeds.stop - 1} overlap the training seeds')
    config = PackingConfig(**e.planning())
    utils = [pack_sequence(datasets.generate(e.dataset, seed=s), policy, 'structured', config,
                           seed=s)['utilization'] for s in seeds]
    return float(np.mean(utils)), dict(policy.meta)


def greedy_curve(run: str | Path, sequences: int = 200,
                 seed_base: int = 1_000_000) -> list[dict]:
    """One row per snapshot (sorted by step): FIELDS. Evaluates only what greedy.csv lacks."""
    run = Path(run)
    snaps = sorted((run / 'snapshots').glob('*.pt'))
    if not snaps:
        raise FileNotFoundError(f'{run}/snapshots/ holds no policy snapshots')
    cache_path = run / 'greedy.csv'
    cached = {}
    if cache_path.is_file():
        with open(cache_path, newline='', encoding='utf-8') as f:
            for row in csv.DictReader(f):
                cached[(row['snapshot'], int(row['sequences']), int(row['seed_base']))] = row
    rows = []
    for snap in snaps:
        key = (snap.name, sequences, seed_base)
        if key not in cached:
            util, meta = greedy_utilization(snap, range(seed_base, seed_base + sequences))
            cached[key] = {'snapshot': snap.name, 'global_step': meta.get('global_step', 0),
                           'wall_s': meta.get('wall_s', 0.0), 'sequences': sequences,
                           'seed_base': seed_base, 'utilization': util}
            print(f'{run}/{snap.name}: step {cached[key]["global_step"]}, '
                  f'{util:.4f}', flush=True)
        rows.append(cached[key])
    with open(cache_path, 'w', newline='', encoding='utf-8') as f:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        writer.writerows(cached.values())
    rows = [{k: (r[k] if k == 'snapshot' else float(r[k])) for k in FIELDS} for r in rows]
    return sorted(rows, key=lambda r: r['global_step'])
