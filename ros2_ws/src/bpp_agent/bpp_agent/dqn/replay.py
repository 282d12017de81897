"""Replay memory of capacity N (Algorithm 1, line 1) for candidate-set transitions.

A transition is (s, a, r, s') where s is stored as the observed heightmap plus the chosen
candidate's rect (enough to rebuild the network input), r is the (n-step) return after the
terminal reward has been spread back, `discount` is gamma^n or 0 when the episode ended, and s'
is the next step's whole candidate set (heightmap, rects, mask, next boxes) so the TD target
can take max_a' Q(s', a'). Numpy ring buffers; sampling returns torch tensors.
"""

from __future__ import annotations

import numpy as np
import torch


class ReplayMemory:
    def __init__(self, capacity: int, grid: tuple[int, int], max_candidates: int,
                 lookahead: int, seed: int | None = None) -> None:
        if capacity <= 0:
            raise ValueError(f'replay capacity must be > 0, got {capacity}')
        length, width = grid
        k = max(int(lookahead), 1)  # keep a zero row so shapes never vanish
        self.capacity = int(capacity)
        self.heightmap = np.zeros((capacity, length, width), np.float32)
        self.rect = np.zeros((capacity, 6), np.float32)
        self.next_boxes = np.zeros((capacity, k, 3), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.discount = np.zeros(capacity, np.float32)
        self.next_heightmap = np.zeros((capacity, length, width), np.float32)
        # Rect entries are cell counts: int16 keeps 100k transitions x 100 candidates small.
        self.next_rects = np.zeros((capacity, max_candidates, 6), np.int16)
        self.next_mask = np.zeros((capacity, max_candidates), bool)
        self.next_next_boxes = np.zeros((capacity, k, 3), np.float32)
        self.size = 0
        self.cursor = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, heightmap: np.ndarray, rect: np.ndarray, next_boxes: np.ndarray,
            reward: float, discount: float, next_heightmap: np.ndarray,
            next_rects: np.ndarray, next_mask: np.ndarray,
            next_next_boxes: np.ndarray) -> None:
        i = self.cursor
        self.heightmap[i] = heightmap
        self.rect[i] = rect
        self.next_boxes[i, :len(next_boxes)] = next_boxes
        self.reward[i] = reward
        self.discount[i] = discount
        self.next_heightmap[i] = next_heightmap
        self.next_rects[i] = next_rects
        self.next_mask[i] = next_mask
        self.next_next_boxes[i, :len(next_next_boxes)] = next_next_boxes
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        if self.size == 0:
            raise ValueError('cannot sample from an empty replay memory')
        idx = self.rng.integers(0, self.size, batch_size)
        return {
            'heightmap': torch.from_numpy(self.heightmap[idx]),
            'rect': torch.from_numpy(self.rect[idx]),
            'next_boxes': torch.from_numpy(self.next_boxes[idx]),
            'reward': torch.from_numpy(self.reward[idx]),
            'discount': torch.from_numpy(self.discount[idx]),
            'next_heightmap': torch.from_numpy(self.next_heightmap[idx]),
            'next_rects': torch.from_numpy(self.next_rects[idx].astype(np.float32)),
            'next_mask': torch.from_numpy(self.next_mask[idx]),
            'next_next_boxes': torch.from_numpy(self.next_next_boxes[idx]),
        }

    def state_dict(self) -> dict:
        names = ('heightmap', 'rect', 'next_boxes', 'reward', 'discount', 'next_heightmap',
                 'next_rects', 'next_mask', 'next_next_boxes')
        out = {n: getattr(self, n)[:self.size].copy() for n in names}
        out.update(size=self.size, cursor=self.cursor, rng=self.rng.bit_generator.state)
        return out

    def load_state_dict(self, state: dict) -> None:
        size = int(state['size'])
        if size > self.capacity:
            raise ValueError(f'saved replay holds {size} > capacity {self.capacity}')
        for name, value in state.items():
            if isinstance(value, np.ndarray):
                getattr(self, name)[:size] = value
        self.size, self.cursor = size, int(state['cursor']) % self.capacity
        self.rng.bit_generator.state = state['rng']
