"""Position-map policy files: config + actor-critic weights (what `bpp pack` / `bpp eval`
load). The training state for resume is train.py's state.pt."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import nn

from bpp_agent.dqn.checkpoint import read_policy_file, shipped_for_grid, write_policy_file
from bpp_agent.ppo.config import PPOConfig, config_from_dict
from bpp_agent.ppo.network import PositionMapNet

FORMAT = 'bpp-ppo-1'
# The shipped checkpoints by the grid they read (config.env.grid): what a PPO policy loads
# when given no file and no setting (the setting-aware choice is policy.resolve_checkpoint's,
# over SHIPPED).
SHIPPED_BY_GRID: dict[tuple[int, int], str] = {
    (10, 10): 'ppo_map_rs125_setting1.pt',  # RS-125 setting 1 (config/ppo_map_rs125.yaml)
    # The cell's container at 1 cm, metric cuts, com, yaw, extreme points, 2 cm margin: the
    # candidate-set actor (config/ppo_cand_metric_cut.yaml, 2,800,640 steps).
    (120, 80): 'ppo_cand_metric_cut.pt',
}
# Every shipped file and the dataset it was trained on (the CUT-2 one is passed by name).
SHIPPED_DATASETS: dict[str, str] = {
    # RS-125 setting 1, the candidate-set actor (config/ppo_cand_rs125.yaml, 600,064 steps):
    # listed first, so it is what `--policy ppo` runs for that setting.
    'ppo_cand_rs125_setting1.pt': 'rs125',
    'ppo_map_rs125_setting1.pt': 'rs125',
    'ppo_map_cut2.pt': 'cut-2',                # config/ppo_map_cut2.yaml
    # CUT-2 under CDRL's rule (`cdrl`), no rotation: the candidate-set actor
    # (config/ppo_cand_cut2_cdrl.yaml, 998,144 steps).
    'ppo_cand_cut2_cdrl.pt': 'cut-2',
    'ppo_cand_metric_cut.pt': 'metric-cut',
}
# The files bpp_agent.policy.resolve_checkpoint chooses among, first preferred.
SHIPPED: tuple[str, ...] = tuple(SHIPPED_DATASETS)


def build_network(config: PPOConfig, n_orientations: int) -> nn.Module:
    """The config's actor-critic: PositionMapNet (network.kind map) or CandidateSetNet
    (candidates; it has one output per candidate slot, whatever the orientations)."""
    if config.network.kind == 'candidates':
        from bpp_agent.ppo.candidate_network import CandidateSetNet
        return CandidateSetNet(config.env.grid, config.network)
    return PositionMapNet(config.env.grid, n_orientations, config.network)


def n_orientations(config: PPOConfig) -> int:
    return 2 if config.env.orientations == 'yaw' else 1


def save_policy(path: str | Path, config: PPOConfig, net: nn.Module,
                meta: dict[str, Any] | None = None) -> None:
    write_policy_file(path, FORMAT, config, net, meta)


def load_policy(path: str | Path, device: str = 'cpu'
                ) -> tuple[nn.Module, PPOConfig, dict]:
    data = read_policy_file(path, FORMAT, 'PPO', device)
    config = config_from_dict(data['config'])
    net = build_network(config, n_orientations(config)).to(device)
    net.load_state_dict(data['model'])
    net.eval()
    return net, config, data.get('meta', {})


def default_checkpoint(grid: tuple[int, int] = (10, 10)) -> Path:
    """The shipped position-map checkpoint for a container grid (L, W cells)."""
    return shipped_for_grid(SHIPPED_BY_GRID, grid, 'PPO')
