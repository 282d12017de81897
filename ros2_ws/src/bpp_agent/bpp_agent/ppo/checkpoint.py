"""Position-map policy files: config + actor-critic weights (what `bpp pack` / `bpp eval`
load). The training state for resume is train.py's state.pt."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from bpp_agent.dqn.checkpoint import shipped_for_grid
from bpp_agent.ppo.config import PPOConfig, config_from_dict
from bpp_agent.ppo.network import PositionMapNet

FORMAT = 'bpp-ppo-1'
# The shipped checkpoints by the grid they read (config.env.grid).
SHIPPED_BY_GRID: dict[tuple[int, int], str] = {
    (10, 10): 'ppo_map_rs125_setting1.pt',  # RS-125 setting 1 (config/ppo_map_rs125.yaml)
}


def build_network(config: PPOConfig, n_orientations: int) -> PositionMapNet:
    return PositionMapNet(config.env.grid, n_orientations, config.network)


def n_orientations(config: PPOConfig) -> int:
    return 2 if config.env.orientations == 'yaw' else 1


def save_policy(path: str | Path, config: PPOConfig, net: PositionMapNet,
                meta: dict[str, Any] | None = None) -> None:
    """Write atomically (a crash mid-write never leaves a truncated checkpoint)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + '.tmp')
    torch.save({'format': FORMAT, 'config': config.to_dict(), 'model': net.state_dict(),
                'meta': dict(meta or {})}, tmp)
    os.replace(tmp, path)


def load_policy(path: str | Path, device: str = 'cpu'
                ) -> tuple[PositionMapNet, PPOConfig, dict]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'PPO checkpoint {path} does not exist')
    data = torch.load(path, map_location=device, weights_only=False)
    if not isinstance(data, dict) or data.get('format') != FORMAT:
        raise ValueError(f'{path} is not a bpp position-map checkpoint (format {FORMAT})')
    config = config_from_dict(data['config'])
    net = build_network(config, n_orientations(config)).to(device)
    net.load_state_dict(data['model'])
    net.eval()
    return net, config, data.get('meta', {})


def default_checkpoint(grid: tuple[int, int] = (10, 10)) -> Path:
    """The shipped position-map checkpoint for a container grid (L, W cells)."""
    return shipped_for_grid(SHIPPED_BY_GRID, grid, 'PPO')
