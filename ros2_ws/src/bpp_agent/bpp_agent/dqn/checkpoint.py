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


def build_network(config: DQNConfig) -> QNetwork:
    return QNetwork(config.env.grid, config.env.height, config.network)


def save_policy(path: str | Path, config: DQNConfig, q_net: QNetwork,
                meta: dict[str, Any] | None = None) -> None:
    """Write atomically (a crash mid-write never leaves a truncated checkpoint)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + '.tmp')
    torch.save({'format': FORMAT, 'config': config.to_dict(), 'model': q_net.state_dict(),
                'meta': dict(meta or {})}, tmp)
    os.replace(tmp, path)


def load_policy(path: str | Path, device: str = 'cpu') -> tuple[QNetwork, DQNConfig, dict]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'DQN checkpoint {path} does not exist')
    data = torch.load(path, map_location=device, weights_only=False)
    if not isinstance(data, dict) or data.get('format') != FORMAT:
        raise ValueError(f'{path} is not a bpp DQN checkpoint (format {FORMAT})')
    config = config_from_dict(data['config'])
    q_net = build_network(config).to(device)
    q_net.load_state_dict(data['model'])
    q_net.eval()
    return q_net, config, data.get('meta', {})


def default_checkpoint() -> Path:
    """The shipped checkpoint: the installed share dir first, then the source checkpoints/."""
    candidates = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / 'bpp_agent' / 'checkpoints')
    candidates.append(Path(__file__).resolve().parents[2] / 'checkpoints')
    for folder in candidates:
        if (folder / DEFAULT_CHECKPOINT).is_file():
            return folder / DEFAULT_CHECKPOINT
    searched = ', '.join(str(c) for c in candidates)
    raise FileNotFoundError(f'no shipped DQN checkpoint {DEFAULT_CHECKPOINT} in {searched}')
