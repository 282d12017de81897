"""The actor-critic over the position map: a convolutional trunk over the state channels, a
1x1-conv actor head with one logit per (orientation, x, y) and a value head (CDRL's layout;
infeasible cells are masked out of the policy before sampling)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.distributions import Categorical

MASKED_LOGIT = -1e8


NETWORK_KINDS = ('map', 'candidates')


@dataclass
class MapNetworkSettings:
    """kind `map`: PositionMapNet (one logit per (orientation, x, y)); `candidates`:
    bpp_agent.ppo.candidate_network.CandidateSetNet (one logit per feasible candidate of the
    env's generator; channels are then its context trunk's, next_boxes must be 0)."""

    channels: tuple[int, ...] = (64, 64, 64, 64)  # 3x3 convs, padding 1 (keeps L x W)
    value_hidden: int = 256
    next_boxes: int = 1                            # next boxes fed in as planes
    kind: str = 'map'
    # kind candidates only:
    max_candidates: int = 200   # K slots (feasible candidates; the lowest tops kept if more)
    d_model: int = 64           # token width
    heads: int = 4
    layers: int = 2             # transformer encoder layers
    ff: int = 128               # feed-forward width in each layer
    context_pool: int = 4       # the heightmap as context_pool x context_pool tokens
    context_cells: int = 16     # larger maps are max-pooled to at most this many cells a side


def _orthogonal(layer: nn.Module, gain: float) -> nn.Module:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class PositionMapNet(nn.Module):
    def __init__(self, grid: tuple[int, int], n_orientations: int,
                 settings: MapNetworkSettings) -> None:
        super().__init__()
        self.grid = tuple(int(g) for g in grid)
        self.n_orientations = int(n_orientations)
        self.settings = settings
        layers: list[nn.Module] = []
        c_in = 1 + 3 * (1 + settings.next_boxes)
        for c in settings.channels:
            layers += [_orthogonal(nn.Conv2d(c_in, c, 3, padding=1), 2 ** 0.5), nn.ReLU()]
            c_in = c
        self.trunk = nn.Sequential(*layers)
        self.actor = _orthogonal(nn.Conv2d(c_in, self.n_orientations, 1), 0.01)
        cells = self.grid[0] * self.grid[1]
        self.critic = nn.Sequential(
            _orthogonal(nn.Conv2d(c_in, 4, 1), 2 ** 0.5), nn.ReLU(), nn.Flatten(),
            _orthogonal(nn.Linear(4 * cells, settings.value_hidden), 2 ** 0.5), nn.ReLU(),
            _orthogonal(nn.Linear(settings.value_hidden, 1), 1.0))

    def forward(self, state: torch.Tensor, mask: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """state (B, C, L, W), mask (B, O*L*W) bool -> masked logits (B, O*L*W), value (B,)."""
        features = self.trunk(state)
        logits = self.actor(features).flatten(1)
        logits = torch.where(mask, logits, torch.full_like(logits, MASKED_LOGIT))
        return logits, self.critic(features).squeeze(-1)

    def act(self, state: torch.Tensor, mask: torch.Tensor, action: torch.Tensor | None = None
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(action, log-prob, entropy over the feasible cells, value); samples when action is
        None."""
        logits, value = self(state, mask)
        return masked_act(logits, value, mask, action)


def masked_act(logits: torch.Tensor, value: torch.Tensor | None, mask: torch.Tensor,
               action: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """(action, log-prob, entropy over the True entries of mask, value) of masked logits;
    samples when action is None. Both PPO actors act through this."""
    dist = Categorical(logits=logits)
    if action is None:
        action = dist.sample()
    # Entropy of the masked distribution: masked entries have p = 0 and add nothing.
    p = dist.probs
    entropy = -(p * torch.where(mask, dist.logits, torch.zeros_like(p))).sum(-1)
    return action, dist.log_prob(action), entropy, value
