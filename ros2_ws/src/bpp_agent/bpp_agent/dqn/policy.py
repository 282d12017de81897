"""`DQNPolicy`: the trained Q-network as a `bpp_agent.policy.Policy` (greedy over candidates)."""

from __future__ import annotations

import numpy as np
import torch

from bpp_agent.dqn.checkpoint import default_checkpoint, grid_mismatch, load_policy
from bpp_agent.dqn.network import QNetwork
from bpp_agent.dqn.observation import step_view


def score_candidates(q_net: QNetwork, obs: dict, info: dict) -> np.ndarray:
    """Q of every candidate of one step in one batched pass; -inf where the mask is False.

    One network row per container (its heightmap is pooled once), each masked to the
    candidates in that container."""
    view = step_view(obs, info)
    heightmaps = np.asarray(obs['heightmaps'], dtype=np.float32)
    container = view['container']
    mask = view['mask'][None] & (container[None] == np.arange(len(heightmaps))[:, None])
    # Pad the next boxes to what the network reads (an env with a shorter lookahead shows
    # zero rows, as at the end of a sequence).
    ahead = np.zeros((max(q_net.settings.next_boxes, len(view['next_boxes']), 1), 3),
                     np.float32)
    ahead[:len(view['next_boxes'])] = view['next_boxes']
    n_rows = len(heightmaps)
    with torch.no_grad():
        q = q_net(torch.from_numpy(heightmaps),
                  torch.from_numpy(view['rects']).unsqueeze(0).expand(n_rows, -1, -1),
                  torch.from_numpy(mask),
                  torch.from_numpy(ahead).unsqueeze(0).expand(n_rows, -1, -1))
    return q.max(dim=0).values.numpy()


class DQNPolicy:
    name = 'dqn'

    def __init__(self, checkpoint: str | None = None, device: str = 'cpu',
                 threads: int | None = 1) -> None:
        # One intra-op thread: the per-step batch is small, and on a loaded 2-core machine
        # torch's thread pool makes a 1 ms decision take 100 ms (measured with bpp pack).
        # Process-wide; threads=None leaves torch's setting alone.
        if threads is not None:
            torch.set_num_threads(threads)
        path = checkpoint if checkpoint is not None else default_checkpoint()
        self.checkpoint = str(path)
        self.q_net, self.config, self.meta = load_policy(path, device)

    def reset(self, seed: int | None = None) -> None:
        """Greedy and stateless: nothing to reset (the seed is accepted for the protocol)."""

    def require_grid(self, grid: tuple[int, ...]) -> None:
        """ValueError unless this checkpoint reads a container of grid (L, W) cells."""
        problem = grid_mismatch(self.checkpoint, self.config, tuple(grid))
        if problem:
            raise ValueError(problem)

    def select(self, obs: dict, info: dict) -> tuple[int, float]:
        self.require_grid(np.shape(obs['heightmaps'])[1:])
        q = score_candidates(self.q_net, obs, info)
        if not np.isfinite(q).any():
            raise ValueError('DQNPolicy.select: no valid candidate in info["action_mask"]')
        action = int(np.argmax(q))
        return action, float(q[action])
