"""The candidate-set actor-critic (PCT's layout over the core's candidates): each feasible
placement is a token (its feature row, bpp_agent.ppo.candidate_observation), the heightmap is a
few context tokens (a small conv trunk, adaptively pooled to context_pool x context_pool cells,
so any grid gives the same number of tokens), the current box is one more token; a transformer
encoder runs over [box, context, candidates] with the empty candidate slots masked out of the
attention, and a pointer head gives one logit per candidate slot (a softmax over the set).
The critic reads the pooled set: the box token, the mean of the context tokens and the mean
of the candidate tokens."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from bpp_agent.ppo.candidate_observation import FEATURES
from bpp_agent.ppo.network import MASKED_LOGIT, MapNetworkSettings, _orthogonal, masked_act

CHUNK = 32  # rows per encoder pass in a large batch (sorted by candidate count)


class CandidateSetNet(nn.Module):
    def __init__(self, grid: tuple[int, int], settings: MapNetworkSettings) -> None:
        super().__init__()
        self.grid = tuple(int(g) for g in grid)
        self.settings = settings
        d, p = int(settings.d_model), int(settings.context_pool)
        self.embed = nn.Sequential(nn.Linear(FEATURES, d), nn.ReLU(), nn.Linear(d, d))
        self.box_embed = nn.Sequential(nn.Linear(3, d), nn.ReLU(), nn.Linear(d, d))
        layers: list[nn.Module] = []
        c_in = 1
        for c in settings.channels:
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.ReLU()]
            c_in = c
        self.trunk = nn.Sequential(*layers, nn.AdaptiveMaxPool2d((p, p)))
        self.context_proj = nn.Linear(c_in, d)
        centres = (torch.arange(p, dtype=torch.float32) + 0.5) / p
        cx, cy = torch.meshgrid(centres, centres, indexing='ij')
        self.register_buffer('context_xy', torch.stack([cx.ravel(), cy.ravel()], -1))
        self.context_pos = nn.Linear(2, d)
        self.type_embed = nn.Parameter(torch.zeros(3, d))  # box, context, candidate
        layer = nn.TransformerEncoderLayer(d, settings.heads, settings.ff, dropout=0.0,
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, settings.layers,
                                             enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.actor = nn.Sequential(nn.Linear(d, d), nn.ReLU(), _orthogonal(nn.Linear(d, 1), 0.01))
        self.critic = nn.Sequential(
            nn.Linear(3 * d, settings.value_hidden), nn.ReLU(),
            _orthogonal(nn.Linear(settings.value_hidden, 1), 1.0))

    def split(self, state: torch.Tensor, k: int, grid: tuple[int, int] | None = None
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The flat observation of a (L, W) grid (default: the trained one) with k slots ->
        heightmap (B, 1, L, W), box (B, 3), features (B, k, F)."""
        length, width = self.grid if grid is None else (int(grid[0]), int(grid[1]))
        cells = length * width
        if state.shape[1] != cells + 3 + k * FEATURES:
            raise ValueError(f'a candidate-set observation of a {length}x{width} grid with {k} '
                             f'slots has {cells + 3 + k * FEATURES} values, got {state.shape[1]}')
        hm = state[:, :cells].reshape(-1, 1, length, width)
        box = state[:, cells:cells + 3]
        feats = state[:, cells + 3:].reshape(len(state), k, FEATURES)
        return hm, box, feats

    def forward(self, state: torch.Tensor, mask: torch.Tensor,
                grid: tuple[int, int] | None = None, value: bool = True
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """state (B, L*W + 3 + K*F), mask (B, K) bool -> masked logits (B, K), value (B,).
        Any grid (L, W) and any K: the set and the pooled context have no fixed size.

        A large batch (the PPO update's minibatches) runs in chunks of rows with similar
        candidate counts, each encoder pass trimmed to its own fullest row: the same result as
        one pass (rows do not interact), with far less padding. value=False skips the critic
        (decisions need the logits only) and returns None for it."""
        batch, k_max = mask.shape
        if batch <= CHUNK or not value:
            return self._forward(state, mask, grid, value)
        order = torch.argsort(mask.sum(1), stable=True)
        parts = [self._forward(state[i], mask[i], grid, True) for i in order.split(CHUNK)]
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(batch, device=order.device)
        logits = torch.cat([p[0] for p in parts])[inverse]
        value = torch.cat([p[1] for p in parts])[inverse]
        return logits, value

    def _forward(self, state: torch.Tensor, mask: torch.Tensor,
                 grid: tuple[int, int] | None, value: bool
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
        batch, k_max = mask.shape
        hm, box, feats = self.split(state, k_max, grid)
        # Only as many slots as the fullest row of this batch run through the encoder (the
        # feasible candidates fill the first slots).
        counts = mask.sum(1)
        k = max(1, int(counts.max())) if batch else 1
        feats, live = feats[:, :k], mask[:, :k]
        # A large map is max-pooled to at most context_cells per side first (the cell's 120 x 80
        # to 15 x 10), so the trunk's cost does not grow with the grid.
        pre_pool = max(1, math.ceil(max(hm.shape[2:]) / int(self.settings.context_cells)))
        if pre_pool > 1:
            hm = F.max_pool2d(hm, pre_pool, ceil_mode=True)
        ctx = self.trunk(hm).flatten(2).transpose(1, 2)               # (B, P*P, C)
        ctx = self.context_proj(ctx) + self.context_pos(self.context_xy) + self.type_embed[1]
        box_t = (self.box_embed(box) + self.type_embed[0]).unsqueeze(1)
        cand = self.embed(feats) + self.type_embed[2]
        tokens = torch.cat([box_t, ctx, cand], 1)
        n_fixed = 1 + ctx.shape[1]
        pad = torch.cat([torch.zeros(batch, n_fixed, dtype=torch.bool, device=mask.device),
                         ~live], 1)
        # No padding (one state, as at decision time): no mask, the encoder's fast path.
        out = self.norm(self.encoder(tokens, src_key_padding_mask=None if live.all() else pad))
        cand_out = out[:, n_fixed:]
        logits = self.actor(cand_out).squeeze(-1)
        logits = torch.where(live, logits, torch.full_like(logits, MASKED_LOGIT))
        if k < k_max:
            logits = torch.cat([logits, torch.full((batch, k_max - k), MASKED_LOGIT,
                                                   dtype=logits.dtype, device=logits.device)], 1)
        if not value:
            return logits, None
        weights = live.float().unsqueeze(-1)
        pooled = (cand_out * weights).sum(1) / weights.sum(1).clamp(min=1.0)
        v = self.critic(torch.cat([out[:, 0], out[:, 1:n_fixed].mean(1), pooled], -1))
        return logits, v.squeeze(-1)

    def act(self, state: torch.Tensor, mask: torch.Tensor, action: torch.Tensor | None = None
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(action, log-prob, entropy over the filled slots, value); samples when action is
        None."""
        logits, value = self(state, mask)
        return masked_act(logits, value, mask, action)
