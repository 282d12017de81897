"""Every hyperparameter of the DQN agent in one dataclass, loaded from and saved to YAML.

A config file has three sections, `env`, `network` and `train`, whose keys are the fields of
`EnvSettings`, `NetworkSettings` and `TrainSettings`; a missing key takes the default below, an
unknown key or a bad value is an error that names it. The checkpoint stores the config it was
trained with, so a checkpoint is always evaluated with the network it was built for.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bpp_sim.packing.reward import DEFAULT_BETAS


class ConfigError(ValueError):
    """A config file or dict that cannot be used; the message names the bad key or value."""


@dataclass
class EnvSettings:
    """The packing problem the agent is trained on (passed to the core's PackingConfig)."""

    dataset: str = 'rs125'           # a bpp_sim.packing.datasets name
    grid: tuple[int, int] = (10, 10)  # container L x W in cells
    height: int = 10                  # container height H in cells
    stability: str = 'stack'          # a bpp_sim.packing.stability rule
    orientations: str = 'yaw'         # 'none' | 'yaw' | 'all'
    lookahead: int = 0                # k next boxes visible in obs['next_boxes']
    candidates: str = 'corners'       # the paper's corner point list | extreme | grid
    max_candidates: int | None = None  # action-space size (None: the core's default)
    sequence_length: int = 150        # boxes per generated sequence
    train_files: int = 2000           # Algorithm 1's F: sequences generated from train seeds
    train_seed: int = 0               # train sequences use seeds train_seed .. train_seed + F - 1
    # Metric datasets: metres added to a box's length and width before rounding up to cells
    # (the agent node's placement_margin, so the network sees the boxes as the cell plans them).
    placement_margin: float = 0.0
    # The shaped step reward's (b1 box, b2 holes, b3 levelness, b4 gradient), as the core's
    # PackingConfig.reward_betas; evaluation does not use it (utilization only).
    reward_betas: tuple[float, float, float, float] = DEFAULT_BETAS
    # Offered only the placements the cell's UR10 reaches without a collision (the core's
    # PackingConfig.robot_packable; metric datasets in the cell's layout).
    robot_packable: bool = False

    def planning(self) -> dict[str, Any]:
        """The core's PackingConfig fields that decide what the agent is offered (rule,
        rotations, candidates, margin, the arm's reach): what an env must use to run this
        checkpoint as trained."""
        return {'stability': self.stability, 'orientations': self.orientations,
                'lookahead': self.lookahead, 'candidates': self.candidates,
                'max_candidates': self.max_candidates,
                'placement_margin': self.placement_margin,
                # Only when on: without it an env keeps its own default (on in arm mode).
                **({'robot_packable': True} if self.robot_packable else {})}

    def check_unseen(self, dataset: str, seeds: range) -> None:
        """ValueError if `seeds` of `dataset` overlap the sequences this run trained on."""
        train = range(self.train_seed, self.train_seed + self.train_files)
        overlap = max(train.start, seeds.start) < min(train.stop, seeds.stop)
        if dataset == self.dataset and overlap:
            raise ValueError(f'evaluation seeds {seeds.start}..{seeds.stop - 1} overlap the '
                             f'checkpoint\'s training seeds {train.start}..{train.stop - 1}')


@dataclass
class NetworkSettings:
    """The Q-network. `inputs: paper` is Fig. 7 of the paper; `multi` adds a feature vector;
    `conv` puts a convolutional trunk before the FC layers."""

    inputs: str = 'paper'             # 'paper' (2 heightmap channels) | 'multi'
    pool: int = 2                     # max-pool kernel and stride over the heightmaps
    hidden: tuple[int, ...] = (800, 400, 200)
    box_dims: bool = True             # multi only: the box's extents at the candidate / (L, W, H)
    position: bool = True             # multi only: the candidate's x, y, z / (L, W, H)
    next_boxes: int = 0               # multi only: how many of obs['next_boxes'] to feed in
    # Channels of a convolutional trunk over the pooled [observed, after] maps of each
    # candidate, before the FC layers (3x3 kernels, the last one stride 2); [] = the paper's
    # flatten.
    conv: tuple[int, ...] = ()


@dataclass
class TrainSettings:
    """Algorithm 1 and its options (CleanRL names where they exist)."""

    seed: int = 1
    total_steps: int = 300_000        # environment steps (boxes placed), over all envs
    num_envs: int = 2                 # gymnasium vector envs collecting experience
    async_envs: bool = True           # AsyncVectorEnv: one process per env (both cores)
    buffer_size: int = 100_000        # replay memory capacity N (transitions)
    batch_size: int = 64
    learning_rate: float = 2.5e-4
    gamma: float = 0.99               # TD discount
    n_step: int = 1                   # n-step TD targets (1 = Algorithm 1)
    double_dqn: bool = False          # Double DQN: online net picks a', target net values it
    rho: float = 0.99                 # discount of the terminal reward spread back (paper)
    terminal_reward: float = 1.0      # weight of the terminal reward T = V_packed / V_container
    step_reward: float = 1.0          # weight of the env's per-step (shaped) reward
    huber_delta: float = 1.0
    max_grad_norm: float = 10.0
    start_epsilon: float = 1.0
    end_epsilon: float = 0.05
    exploration_fraction: float = 0.3  # of total_steps over which epsilon decays linearly
    learning_starts: int = 2_000      # env steps before the first gradient step
    train_frequency: int = 4          # env steps between gradient steps
    target_network_frequency: int = 1_000  # env steps between hard target updates
    tau: float = 1.0                  # 1.0 = hard copy; < 1 = Polyak averaging
    checkpoint_every_s: float = 300.0
    log_every_episodes: int = 20
    rolling_window: int = 200         # episodes in the rolling utilization
    torch_threads: int = 1


@dataclass
class DQNConfig:
    env: EnvSettings = field(default_factory=EnvSettings)
    network: NetworkSettings = field(default_factory=NetworkSettings)
    train: TrainSettings = field(default_factory=TrainSettings)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists) for YAML and checkpoints."""
        def plain(v: Any) -> Any:
            return list(v) if isinstance(v, tuple) else v
        return {s.name: {k: plain(v) for k, v in dataclasses.asdict(getattr(self, s.name)).items()}
                for s in dataclasses.fields(self)}

    def validate(self) -> DQNConfig:
        e, n, t = self.env, self.network, self.train
        checks = [
            (len(e.grid) == 2 and all(int(g) > 0 for g in e.grid), 'env.grid must be [L, W] > 0'),
            (e.height > 0, 'env.height must be > 0'),
            (e.orientations in ('none', 'yaw', 'all'), 'env.orientations must be none|yaw|all'),
            (e.lookahead >= 0, 'env.lookahead must be >= 0'),
            (e.train_files > 0, 'env.train_files must be > 0'),
            (e.max_candidates is None or e.max_candidates >= 1,
             'env.max_candidates must be >= 1 or null'),
            (e.sequence_length > 0, 'env.sequence_length must be > 0'),
            (0.0 <= e.placement_margin < 1.0, 'env.placement_margin must be in [0, 1) m'),
            (len(e.reward_betas) == 4, 'env.reward_betas must be four numbers [b1, b2, b3, b4]'),
            (n.inputs in ('paper', 'multi'), 'network.inputs must be paper|multi'),
            (n.pool >= 1, 'network.pool must be >= 1'),
            (len(n.hidden) > 0 and all(h > 0 for h in n.hidden),
             'network.hidden must be a non-empty list of sizes > 0'),
            (all(c > 0 for c in n.conv), 'network.conv must list channel counts > 0'),
            (0 <= n.next_boxes <= e.lookahead,
             'network.next_boxes must be between 0 and env.lookahead'),
            (t.total_steps > 0, 'train.total_steps must be > 0'),
            (t.num_envs >= 1, 'train.num_envs must be >= 1'),
            (t.buffer_size >= t.batch_size > 0, 'train.buffer_size must be >= batch_size > 0'),
            (0.0 <= t.gamma <= 1.0, 'train.gamma must be in [0, 1]'),
            (0.0 <= t.rho <= 1.0, 'train.rho must be in [0, 1]'),
            (t.n_step >= 1, 'train.n_step must be >= 1'),
            (0.0 <= t.end_epsilon <= t.start_epsilon <= 1.0,
             'train epsilons must satisfy 0 <= end_epsilon <= start_epsilon <= 1'),
            (0.0 < t.exploration_fraction <= 1.0, 'train.exploration_fraction must be in (0, 1]'),
            (t.train_frequency >= 1, 'train.train_frequency must be >= 1'),
            (t.target_network_frequency >= 1, 'train.target_network_frequency must be >= 1'),
            (0.0 < t.tau <= 1.0, 'train.tau must be in (0, 1]'),
            (t.learning_rate > 0, 'train.learning_rate must be > 0'),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)
        return self


_SECTIONS = {'env': EnvSettings, 'network': NetworkSettings, 'train': TrainSettings}


def coerce_section(section: str, cls: type, values: dict[str, Any],
                   defaults: Any = None) -> Any:
    """One config section as a `cls` dataclass: values checked and converted to the type of
    each field; missing keys take `defaults`' values (default: cls())."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(f'unknown key {section}.{key} (known: {", ".join(fields)})')
        default = getattr(cls(), key)
        try:
            if default is None:  # optional integers (max_candidates)
                value = None if value is None else int(value)
            elif isinstance(default, tuple):  # grid, hidden: ints; reward_betas: floats
                kind = float if default and isinstance(default[0], float) else int
                value = tuple(kind(v) for v in value)
            elif isinstance(default, bool):
                if not isinstance(value, bool):
                    raise TypeError('not a boolean')
            elif isinstance(default, int):
                if isinstance(value, bool) or float(value) != int(value):
                    raise TypeError('not an integer')
                value = int(value)
            elif isinstance(default, float):
                value = float(value)
            elif isinstance(default, str):
                value = str(value)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f'{section}.{key}: bad value {value!r} '
                              f'(expected like {default!r}): {exc}') from None
        kwargs[key] = value
    return dataclasses.replace(defaults if defaults is not None else cls(), **kwargs)


def config_from_dict(data: dict[str, Any] | None) -> DQNConfig:
    """Build and validate a config from a nested dict (unknown sections or keys are errors)."""
    data = data or {}
    if not isinstance(data, dict):
        raise ConfigError('a DQN config must be a mapping with sections env, network, train')
    unknown = set(data) - set(_SECTIONS)
    if unknown:
        raise ConfigError(f'unknown section(s) {", ".join(sorted(unknown))} '
                          f'(known: {", ".join(_SECTIONS)})')
    parts = {}
    for name, cls in _SECTIONS.items():
        section = data.get(name) or {}
        if not isinstance(section, dict):
            raise ConfigError(f'section {name} must be a mapping')
        parts[name] = coerce_section(name, cls, section)
    return DQNConfig(**parts).validate()


def read_yaml(path: str | Path) -> Any:
    """A config file's YAML content; ConfigError when missing or not YAML."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f'config file {path} does not exist')
    try:
        return yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {exc}') from None


def load_config(path: str | Path) -> DQNConfig:
    """Read a YAML config file; errors name the file and the bad key."""
    path = Path(path)
    data = read_yaml(path)
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f'{path}: {exc}') from None


def save_config(config: DQNConfig, path: str | Path) -> None:
    import yaml

    Path(path).write_text(yaml.safe_dump(config.to_dict(), sort_keys=False), encoding='utf-8')
