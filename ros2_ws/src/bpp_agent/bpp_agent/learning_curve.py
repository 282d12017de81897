"""The greedy learning curve of a training run: every policy snapshot in RUN/snapshots/ packs
the same held-out sequences greedily, as `bpp eval` would, and the mean utilization is plotted
against the snapshot's wall time and step (training episodes sample from the policy and sit
below what the greedy policy packs). Results are cached in RUN/greedy.csv."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

FIELDS = ('snapshot', 'variant', 'global_step', 'wall_s', 'sequences', 'seed_base',
          'utilization')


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


def policy_variant(kind: str, hole_weight: float | None = None) -> tuple[dict, str]:
    """(make_policy kwargs, the cache's name for them) of a snapshot of this kind: a PPO
    snapshot runs with hole_weight (default HOLE_WEIGHT), a DQN one as it is."""
    if kind != 'ppo':
        return {}, ''
    from bpp_agent.ppo.policy import HOLE_WEIGHT

    weight = HOLE_WEIGHT if hole_weight is None else float(hole_weight)
    return {'hole_weight': weight}, f'hole_weight={weight:g}'


def greedy_utilization(path: str | Path, seeds: range,
                       policy_kwargs: dict | None = None) -> tuple[float, dict]:
    """Mean utilization of a checkpoint's greedy policy on its own dataset's seeds, planned as
    it was trained (rule, rotations, candidates); and the checkpoint's meta."""
    from bpp_agent.policy import make_policy
    from bpp_agent.runner import pack_sequence
    from bpp_sim.packing import datasets
    from bpp_sim.packing.env import PackingConfig

    policy = make_policy(checkpoint_kind(path), checkpoint=str(path), **(policy_kwargs or {}))
    e = policy.config.env
    e.check_unseen(e.dataset, seeds)
    config = PackingConfig(**e.planning())
    utils = [pack_sequence(datasets.generate(e.dataset, seed=s), policy, 'structured', config,
                           seed=s)['utilization'] for s in seeds]
    return float(np.mean(utils)), dict(policy.meta)


def greedy_curve(run: str | Path, sequences: int = 200, seed_base: int = 1_000_000,
                 hole_weight: float | None = None) -> list[dict]:
    """One row per snapshot (sorted by step): FIELDS. Evaluates only what greedy.csv lacks.
    PPO snapshots score with hole_weight (see policy_variant)."""
    run = Path(run)
    snaps = sorted((run / 'snapshots').glob('*.pt'))
    if not snaps:
        raise FileNotFoundError(f'{run}/snapshots/ holds no policy snapshots')
    kind = checkpoint_kind(snaps[0])
    kwargs, variant = policy_variant(kind, hole_weight)
    cache_path = run / 'greedy.csv'
    cached = {}
    if cache_path.is_file():
        with open(cache_path, newline='', encoding='utf-8') as f:
            for row in csv.DictReader(f):
                # Rows from before the variant column are the bare policy (no hole prior).
                if row.get('variant') is None:
                    row['variant'] = policy_variant(kind, 0.0)[1]
                cached[(row['snapshot'], row['variant'], int(row['sequences']),
                        int(row['seed_base']))] = row
    rows = []
    for snap in snaps:
        key = (snap.name, variant, sequences, seed_base)
        if key not in cached:
            util, meta = greedy_utilization(snap, range(seed_base, seed_base + sequences),
                                            kwargs)
            cached[key] = {'snapshot': snap.name, 'variant': variant,
                           'global_step': meta.get('global_step', 0),
                           'wall_s': meta.get('wall_s', 0.0), 'sequences': sequences,
                           'seed_base': seed_base, 'utilization': util}
            print(f'{run}/{snap.name}: step {cached[key]["global_step"]}, '
                  f'{util:.4f}', flush=True)
        rows.append(cached[key])
    with open(cache_path, 'w', newline='', encoding='utf-8') as f:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        writer.writerows(cached.values())
    rows = [{k: (r[k] if k in ('snapshot', 'variant') else float(r[k])) for k in FIELDS}
            for r in rows]
    return sorted(rows, key=lambda r: r['global_step'])
