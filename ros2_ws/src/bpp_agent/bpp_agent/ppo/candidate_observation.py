"""The packing env as a candidate set (PCT's action space): the feasible placements the core's
candidate generator offers (every allowed orientation, the core's exact feasibility mask), each
encoded by a feature vector, plus the heightmap as a global context; the action is a slot of
the set.

One observation is one flat float32 vector, so the PPO loop, its rollout buffer and the Ray
workers carry it unchanged (`state`, as the position map's channels):

    [ heightmap / H  (L * W) | box (l / L, w / W, h / H) | K x FEATURES candidate rows ]

and `mask` (K,) marks the slots that hold a candidate. `CandidateSetNet.split` takes it apart.
The feasible candidates fill the first slots in the env's order; with more than K feasible, the
K with the lowest top (z + dz) are kept (ties: the env's order), a documented prefilter, which
at 10x10 with K = 200 never applies (2 x 10 x 10 positions at most).

Features of a candidate at (x, y), drop height z, oriented size (dx, dy, dz), container
(L, W, H), heightmap h (all in [0, 1] or close):
 0-3  x / L, y / W, (x + dx) / L, (y + dy) / W          where the footprint is
 4-5  z / H, (z + dz) / H                               bottom and top
 6-8  dx / L, dy / W, dz / H                            the oriented box
 9    orientation index (0 / 1 for yaw)
 10   support: share of footprint cells at height z (1 on the floor)
 11   hole depth: (z - mean h under the footprint) / H  (the paper's hole term per cell)
 12-15 contact of each side (-x, +x, -y, +y): the mean over the side's cells of
      clip((h_neighbour - z) / dz, 0, 1), a wall counts 1
 16-19 the neighbours' height over the new top on each side: mean (h_neighbour - (z + dz)) / H,
      clipped to [-1, 1], a wall counts (H - z - dz) / H
 20   the container's highest point after the placement / H
 21   the box's volume / the container's
 22   the footprint's share of cells whose neighbourhood is lower than z (overhang risk): the
      share of the 1-cell ring around the footprint below z, 0 on the floor
All are scale-free, so one encoder reads any grid (10 x 10 or the cell's 120 x 80).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

FEATURES = 23


def state_size(grid: tuple[int, int], max_candidates: int) -> int:
    return int(grid[0]) * int(grid[1]) + 3 + int(max_candidates) * FEATURES


def select_slots(candidates: Any, mask: np.ndarray, max_candidates: int) -> np.ndarray:
    """The env indices of the candidates placed in slots 0.. (feasible only; at most K, the
    lowest tops kept when more, in the env's order)."""
    valid = np.flatnonzero(np.asarray(mask, bool)[:len(candidates.x)])
    if len(valid) > max_candidates:
        top = np.asarray(candidates.z)[valid] + np.asarray(candidates.size)[valid, 2]
        keep = np.argsort(top, kind='stable')[:max_candidates]
        valid = valid[np.sort(keep)]
    return valid


def _side_strips(padded: np.ndarray, x: np.ndarray, y: np.ndarray, dx: int, dy: int
                 ) -> list[np.ndarray]:
    """The neighbour heights along each side of the (dx, dy) footprints at (x, y): -x, +x
    (dy cells each), -y, +y (dx cells each); `padded` is the heightmap with a 1-cell wall."""
    oy = y[:, None] + 1 + np.arange(dy)[None]
    ox = x[:, None] + 1 + np.arange(dx)[None]
    return [padded[x[:, None], oy], padded[(x + dx + 1)[:, None], oy],
            padded[ox, y[:, None]], padded[ox, (y + dy + 1)[:, None]]]


def candidate_features(heightmap: np.ndarray, candidates: Any, index: np.ndarray,
                       size: tuple[int, int, int]) -> np.ndarray:
    """(len(index), FEATURES) float32 for the candidates `index` of one container's list."""
    length, width, height = (int(s) for s in size)
    hm = np.asarray(heightmap)
    hm = np.rint(hm).astype(np.int64) if hm.dtype.kind == 'f' else hm.astype(np.int64)
    out = np.zeros((len(index), FEATURES), np.float32)
    if len(index) == 0:
        return out
    xs = np.asarray(candidates.x)[index].astype(np.int64)
    ys = np.asarray(candidates.y)[index].astype(np.int64)
    zs = np.asarray(candidates.z)[index].astype(np.int64)
    sizes = np.asarray(candidates.size)[index].astype(np.int64)
    orient = np.asarray(candidates.orientation)[index]
    padded = np.full((length + 2, width + 2), height, np.int64)  # the walls: full height
    padded[1:-1, 1:-1] = hm
    ring_pad = np.full((length + 2, width + 2), -1, np.int64)    # outside: never "lower"
    ring_pad[1:-1, 1:-1] = hm
    hm_max = int(hm.max()) if hm.size else 0
    for key in {tuple(s) for s in sizes.tolist()}:
        dx, dy, dz = key
        rows = np.flatnonzero((sizes == key).all(1))
        x, y, z = xs[rows], ys[rows], zs[rows]
        windows = sliding_window_view(hm, (dx, dy))[x, y]               # (n, dx, dy)
        area = dx * dy
        f = out[rows]
        f[:, 0], f[:, 1] = x / length, y / width
        f[:, 2], f[:, 3] = (x + dx) / length, (y + dy) / width
        f[:, 4], f[:, 5] = z / height, (z + dz) / height
        f[:, 6], f[:, 7], f[:, 8] = dx / length, dy / width, dz / height
        f[:, 9] = orient[rows]
        f[:, 10] = (windows == z[:, None, None]).sum((1, 2)) / area
        f[:, 11] = (z - windows.sum((1, 2)) / area) / height
        for k, strip in enumerate(_side_strips(padded, x, y, dx, dy)):
            f[:, 12 + k] = np.clip((strip - z[:, None]) / dz, 0.0, 1.0).mean(1)
            f[:, 16 + k] = np.clip((strip - (z + dz)[:, None]) / height, -1.0, 1.0).mean(1)
        f[:, 20] = np.maximum(hm_max, z + dz) / height
        f[:, 21] = dx * dy * dz / (length * width * height)
        ring = _side_strips(ring_pad, x, y, dx, dy)
        lower = sum(((r >= 0) & (r < z[:, None])).sum(1) for r in ring)
        f[:, 22] = np.where(z > 0, lower / (2 * (dx + dy)), 0.0)
        out[rows] = f
    return out


def encode(heightmap: np.ndarray, box: np.ndarray, candidates: Any, mask: np.ndarray,
           size: tuple[int, int, int], max_candidates: int
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state, slot mask (K,) bool, env index per slot (K,), -1 where empty) of one container."""
    length, width, height = size
    index = np.full(max_candidates, -1, np.int64)
    chosen = select_slots(candidates, mask, max_candidates)
    index[:len(chosen)] = chosen
    rows = np.zeros((max_candidates, FEATURES), np.float32)
    rows[:len(chosen)] = candidate_features(heightmap, candidates, chosen, size)
    dims = np.asarray(box, np.float32)[:3] / np.array([length, width, height], np.float32)
    state = np.concatenate([np.asarray(heightmap, np.float32).ravel() / height, dims,
                            rows.ravel()])
    return state, index >= 0, index


class CandidateSetObservation(gym.Wrapper):
    """obs -> {'state': the flat vector above, 'mask': filled slots}; step() takes a slot.

    One container (the literature's setting); any candidate generator and grid."""

    def __init__(self, env: gym.Env, max_candidates: int) -> None:
        super().__init__(env)
        config = env.unwrapped.config
        if config.n_containers != 1:
            raise ValueError('the candidate-set agent trains in one container, got '
                             f'n_containers={config.n_containers}')
        self.size = tuple(int(s) for s in config.container_size)
        self.max_candidates = int(max_candidates)
        n = state_size(self.size[:2], self.max_candidates)
        self.observation_space = gym.spaces.Dict({
            'state': gym.spaces.Box(-np.inf, np.inf, (n,), np.float32),
            'mask': gym.spaces.MultiBinary(self.max_candidates),
        })
        self.action_space = gym.spaces.Discrete(self.max_candidates)
        self._index = np.full(self.max_candidates, -1, np.int64)

    def _convert(self, obs: dict, info: dict) -> dict[str, np.ndarray]:
        state, mask, self._index = encode(obs['heightmaps'][0], obs['box'], info['candidates'],
                                          info['action_mask'], self.size, self.max_candidates)
        return {'state': state, 'mask': mask.astype(np.int8)}

    def reset(self, **kwargs: Any) -> tuple[dict, dict]:
        obs, info = self.env.reset(**kwargs)
        return self._convert(obs, info), info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        slot = int(action)
        if not 0 <= slot < len(self._index) or self._index[slot] < 0:
            raise ValueError(f'candidate slot {slot} holds no feasible placement')
        obs, reward, terminated, truncated, info = self.env.step(int(self._index[slot]))
        return self._convert(obs, info), reward, terminated, truncated, info
