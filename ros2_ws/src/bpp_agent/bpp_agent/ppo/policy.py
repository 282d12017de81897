"""`MapPolicy`: the trained position-map actor as a `bpp_agent.policy.Policy`.

Greedy: each offered candidate is scored by the actor's logit at its (orientation, x, y) cell,
so the policy runs over any candidate generator (with `grid`, the one it was trained on, that
is every feasible cell of the map)."""

from __future__ import annotations

import numpy as np
import torch

from bpp_agent.ppo.checkpoint import default_checkpoint, load_policy
from bpp_agent.ppo.observation import state_channels


class MapPolicy:
    name = 'ppo'

    def __init__(self, checkpoint: str | None = None, device: str = 'cpu',
                 threads: int | None = 1) -> None:
        # One intra-op thread, as DQNPolicy: per-step batches are tiny.
        if threads is not None:
            torch.set_num_threads(threads)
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
        """The actor's logit of every candidate; -inf where the mask is False."""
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
        return out

    def select(self, obs: dict, info: dict) -> tuple[int, float]:
        scores = self.scores(obs, info)
        if not np.isfinite(scores).any():
            raise ValueError('MapPolicy.select: no valid candidate in info["action_mask"]')
        action = int(np.argmax(scores))
        return action, float(scores[action])
