"""The Q-network of the paper (Fig. 7) and the candidate features it reads.

The agent sees a step as a *candidate set*: the observed heightmap (L, W) of the container, one
row per candidate placement `rect = (x, y, l, w, z, h)` in cells (footprint corner, extents
after rotation, the height it rests at), and a mask of the valid rows. Q(s, a) is computed from
two channels, the observed heightmap and the believed heightmap after placing the box at a,
both divided by the container height H; max-pool, flatten, 800 -> 400 -> 200 -> 1. Every
candidate of a step (and of a minibatch) goes through in one batched forward pass.

`inputs: multi` (the paper's future work) concatenates a feature vector to the flattened maps:
the box extents at the candidate, its position, and the next k visible boxes. `conv: [c1, ..]`
replaces the flatten by 3x3 convolutions over the two pooled maps of each candidate (the last
one stride 2) before the same FC layers.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from bpp_agent.dqn.config import NetworkSettings

RECT_FIELDS = 6  # x, y, l, w, z, h


def pooled_afterstates(pooled: torch.Tensor, rects: torch.Tensor, pool: int,
                       height: float) -> torch.Tensor:
    """max-pool(afterstate / height) without building the afterstate (the believed heightmap
    after the placement, the core's `heightmaps_after`): (M, l, w) pooled maps of the observed
    heightmap / height and (M, 6) rects x, y, l, w, z, h -> (M, l, w).

    A pooled cell the footprint reaches becomes max(its pooled value, (z + h) / height); the
    rest keep theirs. Exact for the core's candidates, whose z is the highest cell under the
    footprint (so z + h tops everything the footprint covers); tests check it against pooling
    `heightmaps_after` at several pool sizes. The replay memory keeps 6 numbers per candidate
    instead of a map, and at 120 x 80 with 4x4 pooling this touches 16x fewer cells than
    building and pooling the full map per candidate."""
    x, y, lx, wy, z, h = rects.unbind(-1)
    n_l, n_w = pooled.shape[-2:]
    rows = torch.arange(n_l, device=rects.device, dtype=rects.dtype) * pool
    cols = torch.arange(n_w, device=rects.device, dtype=rects.dtype) * pool
    # Pooled cell r covers cells [r * pool, (r + 1) * pool): does it meet [x, x + lx)?
    in_x = (rows < (x + lx)[:, None]) & (rows + pool > x[:, None])        # (M, l)
    in_y = (cols < (y + wy)[:, None]) & (cols + pool > y[:, None])        # (M, w)
    footprint = in_x[:, :, None] & in_y[:, None, :]
    top = ((z + h) / height)[:, None, None].to(pooled.dtype)
    return torch.where(footprint, torch.maximum(pooled, top), pooled)


class QNetwork(nn.Module):
    """Q(s, a) for every candidate a of a batch of steps.

    forward(heightmap (B, L, W), rects (B, N, 6), mask (B, N) bool, next_boxes (B, k, 3))
    -> q (B, N) with -inf at masked candidates (only valid rows are computed).
    """

    def __init__(self, grid: tuple[int, int], height: int, settings: NetworkSettings) -> None:
        super().__init__()
        self.grid = (int(grid[0]), int(grid[1]))
        self.height = float(height)
        self.settings = settings
        self.pool = nn.MaxPool2d(settings.pool, ceil_mode=True)
        cells = [math.ceil(g / settings.pool) for g in self.grid]
        pooled = 2 * cells[0] * cells[1]
        self.conv: nn.Sequential | None = None
        if settings.conv:
            # A small trunk that reads local shapes (gaps, steps, edges) anywhere in the map,
            # which the paper's FC layers must learn once per position. 3x3 kernels with
            # padding; the last layer halves the map so the FC input stays near the paper's.
            convs: list[nn.Module] = []
            channels = (2, *settings.conv)
            for i, (c_in, c_out) in enumerate(zip(channels[:-1], channels[1:])):
                stride = 2 if i == len(settings.conv) - 1 else 1
                convs += [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.ReLU()]
            self.conv = nn.Sequential(*convs, nn.Flatten())
            pooled = channels[-1] * math.ceil(cells[0] / 2) * math.ceil(cells[1] / 2)
        sizes = [pooled + self.n_extra_features(), *settings.hidden]
        layers: list[nn.Module] = []
        for n_in, n_out in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(n_in, n_out), nn.ReLU()]
        layers.append(nn.Linear(sizes[-1], 1))
        self.mlp = nn.Sequential(*layers)

    def n_extra_features(self) -> int:
        s = self.settings
        if s.inputs == 'paper':
            return 0
        return 3 * int(s.box_dims) + 3 * int(s.position) + 3 * s.next_boxes

    def extra_features(self, rects: torch.Tensor,
                       next_boxes: torch.Tensor | None) -> torch.Tensor | None:
        """The multi-input vector of M candidates: rects (M, 6), next_boxes (M, k, 3)."""
        if self.settings.inputs == 'paper':
            return None
        scale = rects.new_tensor([self.grid[0], self.grid[1], self.height])
        extras = []
        if self.settings.box_dims:
            extras.append(rects[:, [2, 3, 5]] / scale)
        if self.settings.position:
            extras.append(rects[:, [0, 1, 4]] / scale)
        if self.settings.next_boxes:
            if next_boxes is None or next_boxes.shape[1] < self.settings.next_boxes:
                raise ValueError(f'network.next_boxes = {self.settings.next_boxes} needs as '
                                 'many next boxes in the input')
            extras.append((next_boxes[:, :self.settings.next_boxes] / scale).flatten(1))
        return torch.cat(extras, dim=-1) if extras else None

    def forward(self, heightmap: torch.Tensor, rects: torch.Tensor, mask: torch.Tensor,
                next_boxes: torch.Tensor | None = None) -> torch.Tensor:
        if tuple(heightmap.shape[-2:]) != self.grid:
            raise ValueError(f'heightmap is {tuple(heightmap.shape[-2:])}, '
                             f'the network was built for {self.grid}')
        q = torch.full(mask.shape, -math.inf, dtype=heightmap.dtype, device=heightmap.device)
        if not bool(mask.any()):
            return q
        step, cand = mask.nonzero(as_tuple=True)
        # Only the valid candidates are built and scored: most rows are padding.
        rect = rects[step, cand].to(heightmap.dtype)
        pooled_maps = self.pool(heightmap.unsqueeze(1) / self.height).squeeze(1)  # (B, l, w)
        after = pooled_afterstates(pooled_maps[step], rect, self.settings.pool,
                                   self.height)                                  # (M, l, w)
        extras = self.extra_features(rect, None if next_boxes is None else next_boxes[step])
        if self.conv is not None:
            features = self.conv(torch.stack([pooled_maps[step], after], dim=1))
            if extras is not None:
                features = torch.cat([features, extras], dim=-1)
            q[step, cand] = self.mlp(features).squeeze(-1)
            return q
        pooled_now, pooled_after = pooled_maps.flatten(1), after.flatten(1)  # (B, P), (M, P)
        # The first layer on [pool(h), pool(h'), extras] split by input block: the observed
        # map's part is computed once per step, not once per candidate (same weights and
        # result as nn.Linear on the concatenation).
        first = self.mlp[0]
        n = pooled_now.shape[1]
        hidden = (pooled_now @ first.weight[:, :n].T)[step] + first.bias
        hidden = hidden + pooled_after @ first.weight[:, n:2 * n].T
        if extras is not None:
            hidden = hidden + extras @ first.weight[:, 2 * n:].T
        q[step, cand] = self.mlp[1:](hidden).squeeze(-1)
        return q
