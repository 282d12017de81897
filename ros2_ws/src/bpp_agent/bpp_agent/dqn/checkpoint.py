"""Checkpoint files: a policy file (config + Q-network weights, what `bpp pack` and `bpp eval`
load) and the training state (adds target net, optimizer, replay, counters, for resume)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from bpp_agent.dqn.config import DQNConfig, config_from_dict
from bpp_agent.dqn.network import QNetwork

FORMAT = 'bpp-dqn-1'
DEFAULT_CHECKPOINT = 'dqn_rs125_setting1.pt'
# The shipped checkpoints by the grid they read (config.env.grid; a test checks each file).
SHIPPED_BY_GRID: dict[tuple[int, int], str] = {
    (10, 10): DEFAULT_CHECKPOINT,      # RS-125 setting 1 (config/dqn_multi_volume.yaml)
    (120, 80): 'dqn_metric_cut.pt',    # the 1.2 x 0.8 m container at 1 cm (dqn_metric_cut.yaml)
}
# The files bpp_agent.policy.resolve_checkpoint chooses among, first preferred.
SHIPPED: tuple[str, ...] = tuple(SHIPPED_BY_GRID.values())


def build_network(config: DQNConfig) -> QNetwork:
    return QNetwork(config.env.grid, config.env.height, config.network)


def write_policy_file(path: str | Path, fmt: str, config: Any, model: torch.nn.Module,
                      meta: dict[str, Any] | None = None) -> None:
    """A policy file {format, config, model, meta}, written atomically."""
    from bpp_agent.training_run import save_atomic

    save_atomic({'format': fmt, 'config': config.to_dict(), 'model': model.state_dict(),
                 'meta': dict(meta or {})}, Path(path))


def read_policy_file(path: str | Path, fmt: str, kind: str, device: str = 'cpu') -> dict:
    """A policy file's contents; FileNotFoundError / ValueError that name the file and kind."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{kind} checkpoint {path} does not exist')
    data = torch.load(path, map_location=device, weights_only=False)
    if not isinstance(data, dict) or data.get('format') != fmt:
        raise ValueError(f'{path} is not a bpp {kind} checkpoint (format {fmt})')
    return data


def save_policy(path: str | Path, config: DQNConfig, q_net: QNetwork,
                meta: dict[str, Any] | None = None) -> None:
    write_policy_file(path, FORMAT, config, q_net, meta)


def load_policy(path: str | Path, device: str = 'cpu') -> tuple[QNetwork, DQNConfig, dict]:
    data = read_policy_file(path, FORMAT, 'DQN', device)
    config = config_from_dict(data['config'])
    q_net = build_network(config).to(device)
    q_net.load_state_dict(data['model'])
    q_net.eval()
    return q_net, config, data.get('meta', {})


def grid_mismatch(path: str | Path, config: DQNConfig, grid: tuple[int, ...]) -> str:
    """Why the checkpoint at path cannot read a container of grid (L, W) cells; '' when it can
    (the Q-network reads the whole heightmap, so the grids must be the same)."""
    trained, grid = tuple(int(g) for g in config.env.grid), tuple(int(g) for g in grid[:2])
    if trained == grid:
        return ''
    return (f'DQN checkpoint {path} reads a {trained[0]}x{trained[1]} heightmap, this '
            f'container is {grid[0]}x{grid[1]} cells')


def checkpoint_folders() -> list[Path]:
    """Where shipped checkpoints live: the installed share dirs first, then the source tree."""
    folders = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            folders.append(Path(prefix) / 'share' / 'bpp_agent' / 'checkpoints')
    folders.append(Path(__file__).resolve().parents[2] / 'checkpoints')
    return folders


def default_checkpoint(grid: tuple[int, int] | None = None) -> Path:
    """The shipped checkpoint for a container grid (L, W cells): the Q-network reads the whole
    heightmap, so its grid must be the container's. No grid: the RS-125 one (10 x 10)."""
    if grid is None:
        return find_shipped(DEFAULT_CHECKPOINT)
    return shipped_for_grid(SHIPPED_BY_GRID, grid, 'DQN')


def shipped_for_grid(shipped: dict[tuple[int, int], str], grid: tuple[int, ...],
                     kind: str) -> Path:
    """The file of `shipped` (grid -> name) for this grid (a network reads the whole
    heightmap, so the grids must match); FileNotFoundError saying what is shipped."""
    name = shipped.get(tuple(int(g) for g in grid[:2]))
    if name is None:
        grids = ', '.join(f'{g[0]}x{g[1]} ({n})' for g, n in shipped.items())
        raise FileNotFoundError(f'no shipped {kind} checkpoint for a {grid[0]}x{grid[1]} grid '
                                f'(shipped: {grids}); train one with bpp train and pass it '
                                f'with --checkpoint')
    return find_shipped(name)


def find_shipped(name: str) -> Path:
    """A shipped checkpoint file by name, from the first of checkpoint_folders() holding it."""
    folders = checkpoint_folders()
    for folder in folders:
        if (folder / name).is_file():
            return folder / name
    searched = ', '.join(str(c) for c in folders)
    raise FileNotFoundError(f'no shipped checkpoint {name} in {searched}')
