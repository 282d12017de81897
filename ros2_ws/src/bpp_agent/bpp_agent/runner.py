"""Run one sequence through a packing environment with a policy -> the placements record.

`make_env(name, config)` builds `structured` (bpp_sim.packing.env.StructuredPacking) or
`physics` (bpp_sim.physics.env.PhysicsPacking, imported lazily). `pack_sequence` is what
`bpp pack` and evaluation use; the record is the env's `episode_record()` plus the policy's
name and its times per box: `decision_ms` from the observation to the action (the env's
candidates and masks for the box, then the policy), `policy_ms` the policy's `select` alone.
The literature's per-item times include the feasibility test, so `decision_ms` is the one to
compare with them.
"""

from __future__ import annotations

from dataclasses import asdict, fields
import importlib
import time

import numpy as np

from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.sequence import Sequence
from bpp_sim.robot_packable import select

ENVS = ('structured', 'physics')


def make_env(name: str, config: PackingConfig):
    """A packing env by name; physics takes its config class if it has one."""
    if name == 'structured':
        return StructuredPacking(config)
    if name == 'physics':
        try:
            module = importlib.import_module('bpp_sim.physics.env')
        except ModuleNotFoundError as exc:
            if 'bpp_sim.physics.env'.startswith(str(exc.name)):
                raise ValueError("env 'physics' is not available yet "
                                 "(bpp_sim.physics.env is not built)") from None
            raise
        config_cls = getattr(module, 'PhysicsConfig', None)
        if config_cls is not None and not isinstance(config, config_cls):
            known = {f.name for f in fields(config_cls)}
            config = config_cls(**{k: v for k, v in asdict(config).items() if k in known})
        return module.PhysicsPacking(config)
    raise ValueError(f'unknown env {name!r}; choose from {", ".join(ENVS)}')


def pack_sequence(sequence: Sequence, policy, env_name: str = 'structured',
                  config: PackingConfig | None = None, seed: int | None = None,
                  env=None) -> dict:
    """Pack one sequence; returns the placements record (every box placed or listed).

    config's container is replaced by the sequence's. Pass `env` to reuse one (its config
    must already match the sequence's container)."""
    if env is None:
        env = make_env(env_name, (config or PackingConfig()).for_sequence(sequence))
        try:   # an env made here is closed here (the physics cell, the arm's checker)
            return pack_sequence(sequence, policy, env_name, config, seed, env)
        finally:
            env.close()
    obs, info = env.reset(seed=seed, options={'sequence': sequence})
    policy.reset(seed)
    policy_ms, decision_ms = [], []
    # The physics env in arm mode plans each choice in full before it is taken, as the agent
    # node does: a choice the arm cannot make is masked and the policy asked again.
    arm = getattr(env, 'checker', None) is not None
    check, quick = (env.check_action, env.quick_check) if arm else (None, None)
    done = False
    while not done:
        feasible = info['action_mask'].copy()
        action = 0   # nothing fits the first box: the env ends the episode
        if feasible.any():
            start = time.perf_counter()
            action, _, _ = select(policy, obs, info, check, quick=quick)
            policy_ms.append((time.perf_counter() - start) * 1e3)
            decision_ms.append(policy_ms[-1] + info.get('candidates_ms', 0.0))
            if action is None:
                # No choice planned (select masked each one it tried): stepping on the first
                # of them files the box as the arm's failure.
                action = int(np.flatnonzero(feasible & ~info['action_mask'])[0])
        obs, _, done, _, info = env.step(action)
    record = env.episode_record()
    record['policy'] = policy.name
    record['decision_ms'] = _spread(decision_ms)
    record['policy_ms'] = _spread(policy_ms)
    return record


def _spread(times: list[float]) -> dict[str, float]:
    return {'median': float(np.median(times)) if times else 0.0,
            'p95': float(np.percentile(times, 95)) if times else 0.0}


def utilization_summary(utilizations) -> dict[str, float]:
    """Mean, standard error (of the mean), std, min, median and max of a set of episodes'
    utilizations (fractions): the one summary `bpp pack` and `bpp eval` both print."""
    u = np.asarray(list(utilizations), dtype=float)
    if len(u) == 0:
        raise ValueError('no utilizations to summarise')
    sem = float(u.std(ddof=1) / np.sqrt(len(u))) if len(u) > 1 else 0.0
    return {'sequences': len(u), 'mean': float(u.mean()), 'sem': sem, 'std': float(u.std()),
            'min': float(u.min()), 'median': float(np.median(u)), 'max': float(u.max())}


def summary_text(s: dict[str, float]) -> tuple[str, str]:
    """('mean +- s.e.', 'min / median / max') in %, two decimals: the same strings in the pack
    summary and the eval table, so the two agree digit for digit on the same files."""
    return (f'{100 * s["mean"]:.2f} +- {100 * s["sem"]:.2f}',
            f'{100 * s["min"]:.2f} / {100 * s["median"]:.2f} / {100 * s["max"]:.2f}')
