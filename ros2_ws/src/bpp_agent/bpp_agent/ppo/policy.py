"""`MapPolicy`: the trained position-map actor as a `bpp_agent.policy.Policy`.

Greedy: each offered candidate is scored by the actor's logit at its (orientation, x, y) cell,
so the policy runs over any candidate generator (with `grid`, the one it was trained on, that
is every feasible cell of the map).

The score may also charge for the paper's hole term (bpp_sim.packing.reward): score = logit -
hole_weight * v_hole, v_hole in cells, the empty volume the box would enclose under itself.
The actor was trained on the volume reward alone; this prior, a ranking change at decision time
only, gained about 1 point on held-out validation sequences of both shipped problems (docs/ppo.md),
so HOLE_WEIGHT is the default and hole_weight=0 is the bare actor."""

from __future__ import annotations

import numpy as np
import torch

from bpp_agent.ppo.checkpoint import default_checkpoint, load_policy
from bpp_agent.ppo.observation import state_channels
from bpp_sim.packing.reward import hole_volumes

# Chosen on validation seeds 3,000,000-3,000,499 (never trained on, never evaluated on) among
# 0, 0.25, 0.5, 1: the best on CUT-2 and within 0.1 point of the best on RS-125.
HOLE_WEIGHT = 0.5


class MapPolicy:
    name = 'ppo'

    def __init__(self, checkpoint: str | None = None, device: str = 'cpu',
                 threads: int | None = 1, hole_weight: float = HOLE_WEIGHT) -> None:
        # One intra-op thread, as DQNPolicy: per-step batches are tiny.
        if threads is not None:
            torch.set_num_threads(threads)
        if not hole_weight >= 0:
            raise ValueError(f'hole_weight must be >= 0 (logit per cell of hole), got '
                             f'{hole_weight}')
        self.hole_weight = float(hole_weight)
        if checkpoint is None:
            checkpoint = str(default_checkpoint())
        self.checkpoint = str(checkpoint)
        self.net, self.config, self.meta = load_policy(checkpoint, device)
        e = self.config.env
        self.size = (int(e.grid[0]), int(e.grid[1]), int(e.height))

    def reset(self, seed: int | None = None) -> None:
        """Greedy and stateless: nothing to reset (the seed is accepted for the protocol)."""

    def require_grid(self, grid: tuple[int, ...]) -> None:
        """ValueError unless this checkpoint reads a container of grid (L, W) cells."""
        if tuple(int(g) for g in grid[:2]) != self.size[:2]:
            raise ValueError(f'PPO checkpoint {self.checkpoint} reads a {self.size[0]}x'
                             f'{self.size[1]} heightmap, this container is {grid[0]}x{grid[1]}'
                             ' cells')

    def scores(self, obs: dict, info: dict) -> np.ndarray:
        """The actor's logit of every candidate, less hole_weight * its hole volume (cells);
        -inf where the mask is False."""
        heightmaps = np.asarray(obs['heightmaps'])
        if heightmaps.shape[0] != 1:
            raise ValueError(f'MapPolicy packs one container, the env has {heightmaps.shape[0]}')
        self.require_grid(heightmaps.shape[1:])
        cands = info['candidates']
        mask = np.asarray(info['action_mask'], bool)[:len(cands.x)]
        orientation = np.asarray(cands.orientation)
        n_orientations = self.net.n_orientations
        if (orientation[mask] >= n_orientations).any():
            raise ValueError(f'PPO checkpoint {self.checkpoint} knows {n_orientations} '
                             'orientation(s) (its env.orientations '
                             f'{self.config.env.orientations!r}); the env offers more')
        state = state_channels(heightmaps[0], obs['box'], obs['next_boxes'], self.size,
                               self.net.settings.next_boxes)
        all_cells = torch.ones(1, n_orientations * self.size[0] * self.size[1], dtype=bool)
        with torch.no_grad():
            logits, _ = self.net(torch.from_numpy(state)[None], all_cells)
        logits = logits[0].numpy()
        length, width = self.size[:2]
        cell = (np.minimum(orientation, n_orientations - 1) * length
                + np.asarray(cands.x)) * width + np.asarray(cands.y)
        out = np.full(len(cands.x), -np.inf, np.float32)
        out[mask] = logits[cell[mask]]
        if self.hole_weight:
            i = np.flatnonzero(mask)
            size = np.asarray(cands.size)[i]
            out[i] -= self.hole_weight * hole_volumes(
                heightmaps[0], np.asarray(cands.x)[i], np.asarray(cands.y)[i],
                np.asarray(cands.z)[i], size[:, 0], size[:, 1])
        return out

    def select(self, obs: dict, info: dict) -> tuple[int, float]:
        scores = self.scores(obs, info)
        if not np.isfinite(scores).any():
            raise ValueError('MapPolicy.select: no valid candidate in info["action_mask"]')
        action = int(np.argmax(scores))
        return action, float(scores[action])
