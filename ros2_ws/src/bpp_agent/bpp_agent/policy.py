"""The `Policy` protocol and the `make_policy(name, **kw)` registry.

A policy sees what an environment gives it (obs and info, see docs/architecture.md) and picks
an index into info['candidates'] among those info['action_mask'] allows. The CLI, evaluation,
training baselines and the agent node all build policies here.
"""

from __future__ import annotations

import importlib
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


def learnt_checkpoint(name: str, checkpoint: str | None, grid: tuple[int, ...]) -> str:
    """The checkpoint a learnt policy runs on a container of grid (L, W) cells: `checkpoint`
    if given, else the shipped one for that grid (FileNotFoundError naming what is shipped)."""
    if name not in LEARNT:
        raise ValueError(f'policy {name!r} loads no checkpoint (learnt: {", ".join(LEARNT)})')
    if checkpoint:
        return str(checkpoint)
    module = importlib.import_module(f'bpp_agent.{name}.checkpoint')
    return str(module.default_checkpoint(tuple(grid[:2])))


def make_policy(name: str, **kwargs: Any) -> Policy:
    """Build a policy by name; `dqn` and `ppo` take checkpoint= (and device=), random seed=."""
    return _factory(name)(**kwargs)
