"""Every hyperparameter of the position-map PPO agent in one dataclass, YAML in and out.

Sections as for the DQN (bpp_agent.dqn.config): `env` (the same EnvSettings: the packing
problem), `network` (MapNetworkSettings) and `train` (PPOSettings), plus `ray` (RaySettings:
rollout workers for `bpp train --ray`) and `algorithm: ppo` at the top, which is how `bpp
train` tells the two kinds of config apart.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bpp_agent.dqn.config import ConfigError, EnvSettings, coerce_section, read_yaml
from bpp_agent.ppo.network import NETWORK_KINDS, MapNetworkSettings

ALGORITHM = 'ppo'


@dataclass
class PPOSettings:
    """CleanRL's ppo.py arguments, with its names."""

    seed: int = 1
    total_steps: int = 5_000_000     # environment steps (boxes placed), over all envs
    num_envs: int = 16
    async_envs: bool = False         # AsyncVectorEnv (one process per env) or all in one
    num_steps: int = 64              # steps per env per rollout
    learning_rate: float = 2.5e-4
    anneal_lr: bool = True
    gamma: float = 1.0               # utilization is the undiscounted sum of the step rewards
    gae_lambda: float = 0.95
    num_minibatches: int = 4
    update_epochs: int = 4
    norm_adv: bool = True
    clip_coef: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    reward_scale: float = 10.0       # times the env's step reward (b1 v_box / V)
    checkpoint_every_s: float = 300.0
    snapshots: bool = True           # keep every checkpoint's policy in snapshots/
    rolling_window: int = 500        # episodes in the rolling utilization (and best.pt)
    torch_threads: int = 1
    # A fresh run starts from this policy file's network (latest.pt, a shipped checkpoint;
    # the same network settings), not from random weights; '' : random. --resume ignores it.
    init_from: str = ''


@dataclass
class RaySettings:
    """`bpp train --ray`: rollout workers (Ray actors, one CPU each) x envs in each. Their
    product must be train.num_envs, so a rollout is the same batch on either path."""

    workers: int = 2
    envs_per_worker: int = 8


@dataclass
class PPOConfig:
    env: EnvSettings = field(default_factory=lambda: EnvSettings(
        candidates='grid', lookahead=1, reward_betas=(1.0, 0.0, 0.0, 0.0),
        train_files=100_000))
    network: MapNetworkSettings = field(default_factory=MapNetworkSettings)
    train: PPOSettings = field(default_factory=PPOSettings)
    ray: RaySettings = field(default_factory=RaySettings)

    def to_dict(self) -> dict[str, Any]:
        def plain(v: Any) -> Any:
            return list(v) if isinstance(v, tuple) else v
        data: dict[str, Any] = {'algorithm': ALGORITHM}
        for s in dataclasses.fields(self):
            data[s.name] = {k: plain(v)
                            for k, v in dataclasses.asdict(getattr(self, s.name)).items()}
        return data

    def validate(self) -> PPOConfig:
        e, n, t = self.env, self.network, self.train
        if n.kind not in NETWORK_KINDS:
            raise ConfigError(f'network.kind must be one of {", ".join(NETWORK_KINDS)}, got '
                              f'{n.kind!r}')
        if n.kind == 'map':
            kind_checks = [
                (e.candidates == 'grid',
                 'env.candidates must be grid (every position is an action)'),
                (0 <= n.next_boxes <= e.lookahead,
                 'network.next_boxes must be between 0 and env.lookahead'),
            ]
        else:
            kind_checks = [
                (e.candidates != 'corners-remembered',
                 'env.candidates must be grid, extreme or corners for network.kind candidates'),
                (n.next_boxes == 0, 'network.next_boxes must be 0 for network.kind candidates'),
                (n.max_candidates >= 1, 'network.max_candidates must be >= 1'),
                (min(n.d_model, n.heads, n.layers, n.ff, n.context_pool, n.context_cells) >= 1
                 and n.d_model % n.heads == 0,
                 'network.d_model, heads, layers, ff, context_pool, context_cells must be >= 1 '
                 'and heads must divide d_model'),
            ]
        checks = kind_checks + [
            (len(e.grid) == 2 and all(int(g) > 0 for g in e.grid), 'env.grid must be [L, W] > 0'),
            (e.orientations in ('none', 'yaw'), 'env.orientations must be none|yaw'),
            (len(n.channels) > 0 and all(c > 0 for c in n.channels),
             'network.channels must be a non-empty list of sizes > 0'),
            (n.value_hidden > 0, 'network.value_hidden must be > 0'),
            (t.total_steps > 0, 'train.total_steps must be > 0'),
            (t.num_envs >= 1 and t.num_steps >= 1, 'train.num_envs and num_steps must be >= 1'),
            (t.num_minibatches >= 1 and (t.num_envs * t.num_steps) % t.num_minibatches == 0,
             'train.num_minibatches must divide num_envs * num_steps'),
            (t.update_epochs >= 1, 'train.update_epochs must be >= 1'),
            (0.0 <= t.gamma <= 1.0 and 0.0 <= t.gae_lambda <= 1.0,
             'train.gamma and gae_lambda must be in [0, 1]'),
            (t.learning_rate > 0 and t.clip_coef > 0, 'train.learning_rate and clip_coef > 0'),
            (t.reward_scale > 0, 'train.reward_scale must be > 0'),
            (self.ray.workers >= 1 and self.ray.envs_per_worker >= 1,
             'ray.workers and ray.envs_per_worker must be >= 1'),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)
        return self

    def validate_ray(self) -> PPOConfig:
        """What `bpp train --ray` needs on top of validate()."""
        r, t = self.ray, self.train
        if r.workers * r.envs_per_worker != t.num_envs:
            raise ConfigError(
                f'ray.workers x ray.envs_per_worker must equal train.num_envs (the same '
                f'rollout batch on either path): {r.workers} x {r.envs_per_worker} = '
                f'{r.workers * r.envs_per_worker}, train.num_envs is {t.num_envs}')
        return self


_SECTIONS = {'env': EnvSettings, 'network': MapNetworkSettings, 'train': PPOSettings,
             'ray': RaySettings}


def config_from_dict(data: dict[str, Any] | None) -> PPOConfig:
    data = dict(data or {})
    if data.pop('algorithm', ALGORITHM) != ALGORITHM:
        raise ConfigError(f'not a {ALGORITHM} config')
    unknown = set(data) - set(_SECTIONS)
    if unknown:
        raise ConfigError(f'unknown section(s) {", ".join(sorted(unknown))} '
                          f'(known: algorithm, {", ".join(_SECTIONS)})')
    defaults = PPOConfig()
    parts = {}
    for name, cls in _SECTIONS.items():
        section = data.get(name) or {}
        if not isinstance(section, dict):
            raise ConfigError(f'section {name} must be a mapping')
        parts[name] = coerce_section(name, cls, section, getattr(defaults, name))
    return PPOConfig(**parts).validate()


def load_config(path: str | Path) -> PPOConfig:
    path = Path(path)
    try:
        return config_from_dict(read_yaml(path))
    except ConfigError as exc:
        raise ConfigError(f'{path}: {exc}') from None


def save_config(config: PPOConfig, path: str | Path) -> None:
    import yaml

    Path(path).write_text(yaml.safe_dump(config.to_dict(), sort_keys=False), encoding='utf-8')
