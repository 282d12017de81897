"""The paper's reward (section V.C), in grid cells.

    r_t = b1 v_box/V - b2 v_hole/V + b3 std_t - b4 gradient_t

- v_box: the placed box's volume; V the container's.
- v_hole: the empty volume enclosed under the new box (between its bottom and the surface).
- std_t = 1 / std(heightmap after, as a fraction of H), guarded: the std is floored at
  `std_floor` (default 0.05), so a perfectly level surface scores 1/0.05 = 20, not infinity.
- gradient_t: the mean absolute height step, as a fraction of H, between the new box's top and
  the cells just outside its four sides (container walls contribute nothing).
Defaults DEFAULT_BETAS = (1.0, 1.0, 0.01, 0.1): volume and holes weigh alike; the levelness
term at most 0.2 and the gradient at most 0.1, so they shape without dominating.

Terminal T = V_packed / V (the utilization). `spread_terminal_reward` adds T back to every step
with discount 0.99 per step from the end, before transitions go into replay memory.
"""

from __future__ import annotations

from typing import Sequence as Seq

import numpy as np

DEFAULT_BETAS = (1.0, 1.0, 0.01, 0.1)
DEFAULT_STD_FLOOR = 0.05
DEFAULT_DISCOUNT = 0.99


def reward_terms(before: np.ndarray, after: np.ndarray, x: int, y: int, z: int, dx: int,
                 dy: int, dz: int, height: int,
                 std_floor: float = DEFAULT_STD_FLOOR) -> dict[str, float]:
    """The four terms of r_t for one placement in one container's heightmap."""
    volume = float(before.size * height)
    under = before[x:x + dx, y:y + dy]
    v_hole = float((z - under).sum())  # one placement: a slice beats hole_volumes' integral image
    std = float(np.std(after / height))
    top = z + dz
    steps = []
    if x > 0:
        steps.append(after[x - 1, y:y + dy])
    if x + dx < after.shape[0]:
        steps.append(after[x + dx, y:y + dy])
    if y > 0:
        steps.append(after[x:x + dx, y - 1])
    if y + dy < after.shape[1]:
        steps.append(after[x:x + dx, y + dy])
    gradient = float(np.abs(top - np.concatenate(steps)).mean() / height) if steps else 0.0
    return {'box': dx * dy * dz / volume, 'hole': v_hole / volume,
            'std': 1.0 / max(std, std_floor), 'gradient': gradient}


def window_sums(heightmap: np.ndarray, x: np.ndarray, y: np.ndarray, dx: np.ndarray,
                dy: np.ndarray) -> np.ndarray:
    """Sum of heightmap[x:x+dx, y:y+dy] for many windows at once (integral image)."""
    s = np.zeros((heightmap.shape[0] + 1, heightmap.shape[1] + 1), dtype=np.int64)
    s[1:, 1:] = heightmap.cumsum(0).cumsum(1)
    return s[x + dx, y + dy] - s[x, y + dy] - s[x + dx, y] + s[x, y]


def hole_volumes(heightmap: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                 dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """v_hole in cells for many placements at once: the empty volume a box resting at height z
    on footprint [x, x+dx) x [y, y+dy) encloses between its bottom and the surface (reward_terms'
    v_hole, vectorised; a test holds the two equal)."""
    heightmap = np.asarray(heightmap).astype(np.int64)
    return dx * dy * np.asarray(z, np.int64) - window_sums(heightmap, x, y, dx, dy)


def shaped_reward(terms: dict[str, float], betas: Seq[float] = DEFAULT_BETAS) -> float:
    b1, b2, b3, b4 = betas
    return b1 * terms['box'] - b2 * terms['hole'] + b3 * terms['std'] - b4 * terms['gradient']


def terminal_reward(packed_volume: float, container_volume: float) -> float:
    """T = V_packed / V_container."""
    return float(packed_volume) / float(container_volume)


def spread_terminal_reward(rewards: Seq[float], terminal: float,
                           discount: float = DEFAULT_DISCOUNT) -> np.ndarray:
    """r_t + T * discount^(n-1-t): the terminal reward back-propagated through the episode."""
    r = np.asarray(rewards, dtype=np.float64)
    powers = discount ** np.arange(len(r) - 1, -1, -1, dtype=np.float64)
    return r + terminal * powers
