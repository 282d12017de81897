"""From the packing env's (obs, info) to the agent's candidate set, and the env wrappers the
training loop uses (fixed-shape array observations for the gymnasium vector API; episodes over
dataset files as in Algorithm 1).
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np


def candidate_rects(candidates: Any) -> np.ndarray:
    """(N, 6) float32 rows x, y, l, w, z, h in cells from a core `Candidates` record."""
    size = np.asarray(candidates.size, dtype=np.float32)
    return np.column_stack([
        np.asarray(candidates.x, np.float32), np.asarray(candidates.y, np.float32),
        size[:, 0], size[:, 1], np.asarray(candidates.z, np.float32), size[:, 2],
    ]).astype(np.float32)


def step_view(obs: dict, info: dict) -> dict[str, np.ndarray]:
    """The agent's view of one step: container 0's heightmap, the candidates' rects (and
    containers), the action mask and the next boxes."""
    for key in ('heightmaps', 'box'):
        if key not in obs:
            raise KeyError(f'packing obs has no {key!r} (keys: {sorted(obs)})')
    for key in ('action_mask', 'candidates'):
        if key not in info:
            raise KeyError(f'packing info has no {key!r} (keys: {sorted(info)})')
    heightmaps = np.asarray(obs['heightmaps'], dtype=np.float32)
    candidates = info['candidates']
    mask = np.asarray(info['action_mask'], dtype=bool)
    next_boxes = np.asarray(obs.get('next_boxes', np.zeros((0, 3))), dtype=np.float32)
    return {
        'heightmap': heightmaps[0],
        'container': np.asarray(candidates.container, dtype=np.int64),
        'rects': candidate_rects(candidates),
        'mask': mask,
        'next_boxes': next_boxes.reshape(-1, 3),
    }


class CandidateObservation(gym.Wrapper):
    """Replaces obs by fixed-shape arrays {heightmap, rects, mask, next_boxes} so vector envs
    can stack them; the original info passes through. One-container training only."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        spaces = env.observation_space
        n_containers, length, width = spaces['heightmaps'].shape
        if n_containers != 1:
            raise ValueError('DQN training uses one container (the literature protocol), '
                             f'the env has {n_containers}')
        n = int(env.action_space.n)
        # At least one next-box row: gymnasium spaces and replay buffers dislike empty axes.
        self.lookahead = max(int(spaces['next_boxes'].shape[0]), 1)
        big = np.float32(1e6)
        self.observation_space = gym.spaces.Dict({
            'heightmap': gym.spaces.Box(0, big, (length, width), np.float32),
            'rects': gym.spaces.Box(-big, big, (n, 6), np.float32),
            'mask': gym.spaces.MultiBinary(n),
            'next_boxes': gym.spaces.Box(0, big, (self.lookahead, 3), np.float32),
        })

    def _convert(self, obs: dict, info: dict) -> dict[str, np.ndarray]:
        view = step_view(obs, info)
        ahead = np.zeros((self.lookahead, 3), np.float32)
        ahead[:len(view['next_boxes'])] = view['next_boxes']
        return {'heightmap': view['heightmap'], 'rects': view['rects'],
                'mask': view['mask'].astype(np.int8), 'next_boxes': ahead}

    def reset(self, **kwargs: Any) -> tuple[dict, dict]:
        obs, info = self.env.reset(**kwargs)
        return self._convert(obs, info), info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(int(action))
        return self._convert(obs, info), reward, terminated, truncated, info


class DatasetEpisodes(gym.Wrapper):
    """Each reset packs the next dataset file: files offset, offset + stride, ... cycling over
    `n_files` seeds (Algorithm 1: for episode, for file). `make_sequence(index)` builds one."""

    def __init__(self, env: gym.Env, make_sequence: Callable[[int], Any], n_files: int,
                 offset: int = 0, stride: int = 1) -> None:
        super().__init__(env)
        self.make_sequence = make_sequence
        self.n_files = int(n_files)
        self.stride = int(stride)
        self.file = int(offset) % self.n_files
        self.first = True

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        if not self.first:
            self.file = (self.file + self.stride) % self.n_files
        self.first = False
        options = dict(options or {})
        options['sequence'] = self.make_sequence(self.file)
        return self.env.reset(seed=seed, options=options)
