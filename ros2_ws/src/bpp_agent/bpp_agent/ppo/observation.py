"""The packing env as a position map: the state as image channels, the action as a cell of
an (orientation, x, y) map, and the env's feasibility mask laid out on that map (CDRL's action
space; the core's `grid` candidates are every position, so the map and the candidate list
describe the same placements)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from bpp_sim.packing.candidates import ORIENTATIONS


def state_channels(heightmap: np.ndarray, box: np.ndarray, next_boxes: np.ndarray,
                   size: tuple[int, int, int], n_next: int) -> np.ndarray:
    """(1 + 3 (1 + n_next), L, W) float32: the heightmap / H, then the current box's and the
    next n_next boxes' (l / L, w / W, h / H), each a constant plane (CDRL's input)."""
    length, width, height = size
    scale = np.array([length, width, height], np.float32)
    dims = np.zeros((1 + n_next, 3), np.float32)
    dims[0] = np.asarray(box, np.float32) / scale
    ahead = np.asarray(next_boxes, np.float32).reshape(-1, 3)[:n_next]
    dims[1:1 + len(ahead)] = ahead / scale
    planes = np.broadcast_to(dims.reshape(-1, 1, 1), (dims.size, length, width))
    return np.concatenate([np.asarray(heightmap, np.float32)[None] / height, planes])


def map_index(candidates: Any, mask: np.ndarray, grid: tuple[int, int],
              n_orientations: int) -> np.ndarray:
    """(O * L * W,) int64: the candidate index placed at each map cell, -1 where none is
    feasible. Map cell = (orientation * L + x) * W + y."""
    length, width = grid
    index = np.full(n_orientations * length * width, -1, np.int64)
    valid = np.flatnonzero(np.asarray(mask, bool)[:len(candidates.x)])
    if len(valid):
        cell = ((np.asarray(candidates.orientation)[valid] * length
                 + np.asarray(candidates.x)[valid]) * width + np.asarray(candidates.y)[valid])
        index[cell] = valid
    return index


class PositionMapObservation(gym.Wrapper):
    """obs -> {'state': channels, 'mask': feasible map cells}; step() takes a map cell.

    Needs the core's `grid` candidates in one container (every position is a candidate, so
    every feasible map cell has one)."""

    def __init__(self, env: gym.Env, n_next: int = 0) -> None:
        super().__init__(env)
        config = env.unwrapped.config
        if config.candidates != 'grid' or config.n_containers != 1:
            raise ValueError('the position-map agent needs candidates=grid and one container, '
                             f'got candidates={config.candidates!r}, '
                             f'n_containers={config.n_containers}')
        if n_next > config.lookahead:
            raise ValueError(f'n_next {n_next} > the env lookahead {config.lookahead}')
        self.size = tuple(config.container_size)
        self.n_next = int(n_next)
        self.n_orientations = len(ORIENTATIONS[config.orientations])
        self.grid = self.size[:2]
        channels = 1 + 3 * (1 + self.n_next)
        n = self.n_orientations * self.grid[0] * self.grid[1]
        self.observation_space = gym.spaces.Dict({
            'state': gym.spaces.Box(0.0, np.inf, (channels, *self.grid), np.float32),
            'mask': gym.spaces.MultiBinary(n),
        })
        self.action_space = gym.spaces.Discrete(n)
        self._index = np.full(n, -1, np.int64)

    def _convert(self, obs: dict, info: dict) -> dict[str, np.ndarray]:
        self._index = map_index(info['candidates'], info['action_mask'], self.grid,
                                self.n_orientations)
        state = state_channels(obs['heightmaps'][0], obs['box'], obs['next_boxes'],
                               self.size, self.n_next)
        return {'state': state, 'mask': (self._index >= 0).astype(np.int8)}

    def reset(self, **kwargs: Any) -> tuple[dict, dict]:
        obs, info = self.env.reset(**kwargs)
        return self._convert(obs, info), info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        cell = int(action)
        if not 0 <= cell < len(self._index) or self._index[cell] < 0:
            raise ValueError(f'map cell {cell} is not a feasible placement')
        obs, reward, terminated, truncated, info = self.env.step(int(self._index[cell]))
        return self._convert(obs, info), reward, terminated, truncated, info
