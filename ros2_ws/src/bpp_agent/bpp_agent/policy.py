"""The `Policy` protocol and the `make_policy(name, **kw)` registry.

A policy sees what an environment gives it (obs and info, see docs/architecture.md) and picks
an index into info['candidates'] among those info['action_mask'] allows. The CLI, evaluation,
training baselines and the agent node all build policies here.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import importlib
from pathlib import Path
from typing import Any, Callable, Protocol, runtime_checkable

# name -> "module:attribute", imported lazily so `dqn` (torch) costs nothing until used.
REGISTRY: dict[str, str] = {
    'random': 'bpp_agent.heuristics:RandomPolicy',
    'first-fit': 'bpp_agent.heuristics:FirstFitPolicy',
    'dbl': 'bpp_agent.heuristics:DBLPolicy',
    'hm': 'bpp_agent.heuristics:HeightmapMinPolicy',
    'best-fit': 'bpp_agent.heuristics:BestFitPolicy',
    'bin-first-fit': 'bpp_agent.heuristics:BinFirstFitPolicy',
    'bin-next-fit': 'bpp_agent.heuristics:BinNextFitPolicy',
    'bin-worst-fit': 'bpp_agent.heuristics:BinWorstFitPolicy',
    'dqn': 'bpp_agent.dqn.policy:DQNPolicy',
    'ppo': 'bpp_agent.ppo.policy:MapPolicy',
}


@runtime_checkable
class Policy(Protocol):
    name: str

    def reset(self, seed: int | None = None) -> None:
        ...

    def select(self, obs: dict, info: dict) -> tuple[int, float]:
        """(index into info['candidates'], the policy's score for it)."""
        ...


def policy_names() -> list[str]:
    return list(REGISTRY)


def _factory(name: str) -> Callable[..., Policy]:
    if name not in REGISTRY:
        raise ValueError(f'unknown policy {name!r}; choose from {", ".join(REGISTRY)}')
    module_name, attr = REGISTRY[name].split(':')
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if module_name.startswith(str(exc.name)):
            raise ValueError(f'policy {name!r} is not available yet ({module_name} is not '
                             f'built)') from None
        raise
    return getattr(module, attr)


LEARNT = ('dqn', 'ppo')  # the policies that load a checkpoint
# What the cell runs when no policy is named (bpp demo, the agent node, the launch file): the
# learnt policy that packs the cell's problem best, and the heuristic run when no shipped
# checkpoint of it fits the setting (another container size or rule).
CELL_POLICY, CELL_FALLBACK = 'ppo', 'dbl'


class CheckpointError(ValueError):
    """No checkpoint fits the requested setting (the message lists the shipped ones)."""


@dataclass(frozen=True)
class Setting:
    """What a learnt policy is asked to run under, or what a checkpoint was trained for.
    None leaves a field unconstrained."""

    grid: tuple[int, int]
    rule: str | None = None
    orientations: str | None = None
    candidates: str | None = None

    def _fields(self) -> list[tuple[str, str, str | None]]:
        return [('rule', 'stability', self.rule),
                ('orientations', 'orientations', self.orientations),
                ('candidates', 'candidates', self.candidates)]

    def describe(self) -> str:
        parts = [f'grid {self.grid[0]}x{self.grid[1]}']
        parts += [f'{k} {v}' for k, _, v in self._fields() if v is not None]
        return ', '.join(parts)

    def flags(self) -> str:
        """The bpp pack / eval flags that ask for this setting."""
        return ' '.join(f'--{flag} {v}' for _, flag, v in self._fields() if v is not None)


@functools.lru_cache(maxsize=32)
def _trained(name: str, path: str, mtime: float) -> Setting:
    module = importlib.import_module(f'bpp_agent.{name}.checkpoint')
    _, config, _ = module.load_policy(path)
    e = config.env
    from bpp_sim.packing.stability import check_rule
    return Setting((int(e.grid[0]), int(e.grid[1])), check_rule(e.stability), e.orientations,
                   e.candidates)


def trained_setting(name: str, path: str | Path) -> Setting:
    """The setting a learnt policy's checkpoint was trained for, read from the file
    (FileNotFoundError / ValueError naming the file when it is not a checkpoint of `name`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{name.upper()} checkpoint {path} does not exist')
    return _trained(name, str(path.resolve()), path.stat().st_mtime)


@functools.lru_cache(maxsize=32)
def _ppo_network_kind(path: str, mtime: float) -> str:
    """network.kind of a PPO checkpoint: map (reads its own grid only) or candidates (any)."""
    from bpp_agent.ppo.checkpoint import load_policy
    return load_policy(path)[1].network.kind


def _n_orientations(orientations: str) -> int:
    return {'none': 1, 'yaw': 2, 'all': 6}.get(orientations, 6)


def checkpoint_mismatch(name: str, path: str | Path,
                        requested: Setting) -> tuple[list[str], list[str]]:
    """(what differs but can run, what cannot run) between the checkpoint at path and the
    requested setting, each as 'rule: trained stack, asked cdrl'."""
    from bpp_sim.packing.stability import check_rule

    trained = trained_setting(name, path)
    soft, hard = [], []
    any_grid = name == 'ppo' and _ppo_network_kind(str(Path(path).resolve()),
                                                   Path(path).stat().st_mtime) == 'candidates'
    if tuple(requested.grid[:2]) != trained.grid and any_grid:
        soft.append(f'grid: trained {trained.grid[0]}x{trained.grid[1]}, asked '
                    f'{requested.grid[0]}x{requested.grid[1]}')
    elif tuple(requested.grid[:2]) != trained.grid:
        hard.append(f'grid: trained {trained.grid[0]}x{trained.grid[1]}, asked '
                    f'{requested.grid[0]}x{requested.grid[1]} (the network reads the whole '
                    f'heightmap)')
    asked_rule = check_rule(requested.rule) if requested.rule is not None else None
    for field_name, asked in (('rule', asked_rule), ('orientations', requested.orientations),
                              ('candidates', requested.candidates)):
        mine = getattr(trained, field_name)
        if asked is not None and asked != mine:
            soft.append(f'{field_name}: trained {mine}, asked {asked}')
    # The position-map actor has one output plane per orientation it was trained with.
    if name == 'ppo' and requested.orientations is not None and \
            _n_orientations(requested.orientations) > _n_orientations(trained.orientations):
        hard.append(f'orientations: the actor knows {trained.orientations} only, asked '
                    f'{requested.orientations}')
    return soft, hard


def _shipped(name: str) -> list[Path]:
    from bpp_agent.dqn.checkpoint import find_shipped
    module = importlib.import_module(f'bpp_agent.{name}.checkpoint')
    return [find_shipped(n) for n in module.SHIPPED]


def resolve_checkpoint(name: str, checkpoint: str | None, grid: tuple[int, ...],
                       rule: str | None = None, orientations: str | None = None,
                       candidates: str | None = None, allow_mismatch: bool = False) -> str:
    """The checkpoint a learnt policy runs for the requested setting (grid (L, W) cells,
    stability rule, orientations, candidate generator; None: any).

    Without `checkpoint`: the first shipped checkpoint trained for exactly that setting. With
    one: that file, if it was trained for the setting. Otherwise CheckpointError, listing the
    shipped checkpoints, what each was trained for and the flags that would match it. With
    allow_mismatch a different rule, orientations or candidates is accepted (without a
    checkpoint: the shipped one of the grid that differs least); a grid the network cannot read
    never is."""
    if name not in LEARNT:
        raise ValueError(f'policy {name!r} loads no checkpoint (learnt: {", ".join(LEARNT)})')
    requested = Setting((int(grid[0]), int(grid[1])), rule, orientations, candidates)
    kind = name.upper()

    def listing() -> str:
        from bpp_sim.packing.benchmarks import BENCHMARKS
        rows = []
        for path in _shipped(name):
            t = trained_setting(name, path)
            presets = [b.name for b in BENCHMARKS.values() if b.unit == 'cells'
                       and tuple(b.container[:2]) == t.grid
                       and (b.flags['stability'], b.flags['orientations'],
                            b.flags['candidates']) == (t.rule, t.orientations, t.candidates)]
            also = f' or --benchmark {presets[0]}' if presets else ''
            rows.append(f'{path.name} ({t.describe()}; matched by a {t.grid[0]}x{t.grid[1]} '
                        f'container with {t.flags()}{also})')
        return '; '.join(rows)

    if checkpoint:
        soft, hard = checkpoint_mismatch(name, checkpoint, requested)
        if hard or (soft and not allow_mismatch):
            hint = '' if hard else ' (--allow-mismatch runs it anyway)'
            raise CheckpointError(f'{kind} checkpoint {checkpoint} was not trained for '
                                  f'{requested.describe()}: {"; ".join(hard + soft)}{hint}. '
                                  f'Shipped: {listing()}')
        return str(checkpoint)
    ranked = []
    for order, path in enumerate(_shipped(name)):
        soft, hard = checkpoint_mismatch(name, path, requested)
        if not hard and (allow_mismatch or not soft):
            ranked.append((len(soft), order, path))
    if not ranked:
        hint = '' if allow_mismatch else (', or --allow-mismatch to run the closest shipped '
                                          'one')
        raise CheckpointError(f'no shipped {kind} checkpoint was trained for '
                              f'{requested.describe()}. Shipped: {listing()}. Pass one with '
                              f'--checkpoint (train it with bpp train){hint}')
    return str(min(ranked)[2])


def policy_for_setting(name: str, checkpoint: str | None, grid: tuple[int, ...],
                       fallback: str | None = None, **setting: Any) -> tuple[str, str, str]:
    """(policy, checkpoint, note) to run for a setting (resolve_checkpoint's keywords).

    A heuristic runs as it is: (name, '', ''). A learnt policy takes its checkpoint from
    resolve_checkpoint. When no checkpoint was given and no shipped one fits, `fallback` (a
    heuristic) runs instead and `note` says why; without a fallback, or when the given
    checkpoint does not fit, the CheckpointError (or FileNotFoundError) is raised."""
    if name not in LEARNT:
        return name, '', ''
    try:
        return name, resolve_checkpoint(name, checkpoint, grid, **setting), ''
    except CheckpointError as exc:
        if checkpoint or not fallback:
            raise
        if fallback in LEARNT:
            raise ValueError(f'fallback policy {fallback!r} loads a checkpoint too; '
                             f'name a heuristic') from None
        return fallback, '', f'no shipped {name} checkpoint fits ({exc}); running {fallback}'


def make_policy(name: str, **kwargs: Any) -> Policy:
    """Build a policy by name; `dqn` and `ppo` take checkpoint= (and device=), random seed=."""
    return _factory(name)(**kwargs)
