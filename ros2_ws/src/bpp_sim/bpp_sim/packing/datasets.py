"""Box sequences from a seed: RS-125, the AAAI 2021 sets (RS, CUT-1, CUT-2), metric cuts.

- `rs125`: 10x10x10 bin, edges uniform in 1..5 (125 types), density 1: PCT's setting-1 data.
- `aaai-rs`: 10x10x10, edges uniform in 2..5 (64 types).
- `cut-1`, `cut-2`: the 10x10x10 bin cut into items with edges 2..5 (so 100% is achievable);
  CUT-1 orders them by the bottom z of their place in the cut (ties at random), CUT-2 lets an
  item arrive only after every item it rests on (a random such order).
- `metric-cut`: a real container (default 1.2 x 0.8 x 0.8 m) cut into parcels with edges in
  [0.1, 0.4] m on a `resolution` lattice (so a grid packing at that resolution can reach 100%),
  masses from a density of 50..250 kg/m^3; order `support` (as CUT-2, default), `z` or `random`.
  The paper's "custom dataset with known baseline efficiency".
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bpp_sim.packing.sequence import Box, Sequence


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def uniform_boxes(seed: int | np.random.Generator | None, n: int, low: int, high: int,
                  container: tuple[int, int, int] = (10, 10, 10), name: str = 'uniform',
                  density: float | None = 1.0) -> Sequence:
    """n boxes with each edge uniform in low..high cells (mass = density x volume)."""
    sizes = _rng(seed).integers(low, high + 1, size=(n, 3))
    boxes = [Box(f'b{i}', tuple(int(v) for v in s),
                 None if density is None else float(density * np.prod(s)))
             for i, s in enumerate(sizes)]
    return Sequence(container, boxes, 'cells', {'dataset': name})


def rs125(seed: int | np.random.Generator | None = None, n: int = 150) -> Sequence:
    """RS-125 (PCT setting 1): 10x10x10 bin, edges 1..5, density 1."""
    return uniform_boxes(seed, n, 1, 5, name='rs125')


def aaai_rs(seed: int | np.random.Generator | None = None, n: int = 150) -> Sequence:
    """AAAI 2021 RS: 10x10x10 bin, edges 2..5 (64 types), uniform."""
    return uniform_boxes(seed, n, 2, 5, name='aaai-rs')


def cut_blocks(rng: np.random.Generator, size: tuple[int, int, int], low: int,
               high: int) -> list[tuple[tuple[int, int, int], tuple[int, int, int]]]:
    """Guillotine-cut a block of `size` lattice units into blocks with every edge in
    low..high: while some edge is longer than high, cut it at a random place leaving both
    parts >= low. Returns [(min corner, size)]."""
    if any(s < low for s in size):
        raise ValueError(f'cannot cut {size} into pieces with edges >= {low}')
    todo = [((0, 0, 0), tuple(size))]
    done = []
    while todo:
        corner, dims = todo.pop()
        long_axes = [a for a in range(3) if dims[a] > high]
        if not long_axes:
            done.append((corner, dims))
            continue
        axis = int(rng.choice(long_axes))
        cut = int(rng.integers(low, dims[axis] - low + 1))
        first = list(dims)
        first[axis] = cut
        second = list(dims)
        second[axis] = dims[axis] - cut
        corner2 = list(corner)
        corner2[axis] += cut
        todo += [(corner, tuple(first)), (tuple(corner2), tuple(second))]
    return done


def _rests_on(blocks) -> list[set[int]]:
    """For each block, the blocks directly under it (touching top to bottom, overlapping)."""
    below: list[set[int]] = [set() for _ in blocks]
    for i, ((x, y, z), (dx, dy, _)) in enumerate(blocks):
        for j, ((u, v, w), (du, dv, dw)) in enumerate(blocks):
            if w + dw == z and u < x + dx and x < u + du and v < y + dy and y < v + dv:
                below[i].add(j)
    return below


def order_blocks(rng: np.random.Generator, blocks, order: str) -> list[int]:
    """Arrival order of cut blocks: 'z' (bottom z, ties random), 'support' (after all the
    blocks under it, random otherwise) or 'random'."""
    n = len(blocks)
    if order == 'random':
        return rng.permutation(n).tolist()
    if order == 'z':
        tie = rng.random(n)
        return sorted(range(n), key=lambda i: (blocks[i][0][2], tie[i]))
    if order != 'support':
        raise ValueError(f"order must be 'z', 'support' or 'random', got {order!r}")
    below = _rests_on(blocks)
    arrived: set[int] = set()
    out = []
    while len(out) < n:
        ready = [i for i in range(n) if i not in arrived and below[i] <= arrived]
        pick = int(rng.choice(ready))
        arrived.add(pick)
        out.append(pick)
    return out


def _cut_sequence(seed, order: str, name: str) -> Sequence:
    rng = _rng(seed)
    blocks = cut_blocks(rng, (10, 10, 10), 2, 5)
    sizes = [blocks[i][1] for i in order_blocks(rng, blocks, order)]
    boxes = [Box(f'b{i}', s, float(np.prod(s))) for i, s in enumerate(sizes)]
    return Sequence((10, 10, 10), boxes, 'cells', {'dataset': name, 'optimum': 1.0})


def cut_1(seed: int | np.random.Generator | None = None) -> Sequence:
    """AAAI 2021 CUT-1: the bin cut into items (edges 2..5), ordered by bottom z."""
    return _cut_sequence(seed, 'z', 'cut-1')


def cut_2(seed: int | np.random.Generator | None = None) -> Sequence:
    """AAAI 2021 CUT-2: the same cut, an item arriving only after everything it rests on."""
    return _cut_sequence(seed, 'support', 'cut-2')


def metric_cut(seed: int | np.random.Generator | None = None,
               container: tuple[float, float, float] = (1.2, 0.8, 0.8),
               resolution: float = 0.01, min_edge: float = 0.1, max_edge: float = 0.4,
               order: str = 'support', density: tuple[float, float] = (50.0, 250.0)
               ) -> Sequence:
    """A real container cut into parcels (metres, with masses in kg); optimum 100%."""
    rng = _rng(seed)
    cells = [int(round(c / resolution)) for c in container]
    low, high = int(round(min_edge / resolution)), int(round(max_edge / resolution))
    if any(abs(c * resolution - s) > 1e-9 for c, s in zip(cells, container)):
        raise ValueError(f'container {container} is not a whole number of {resolution} m '
                         f'cells')
    blocks = cut_blocks(rng, tuple(cells), low, high)
    boxes = []
    for k, i in enumerate(order_blocks(rng, blocks, order)):
        size = tuple(round(s * resolution, 9) for s in blocks[i][1])
        mass = float(rng.uniform(*density) * np.prod(size))
        boxes.append(Box(f'p{k}', size, round(mass, 3)))
    meta: dict[str, Any] = {'dataset': 'metric-cut', 'optimum': 1.0,
                            'resolution': resolution, 'order': order}
    return Sequence(tuple(container), boxes, 'm', meta)


GENERATORS = {'rs125': rs125, 'aaai-rs': aaai_rs, 'cut-1': cut_1, 'cut-2': cut_2,
              'metric-cut': metric_cut}


def generate(name: str, seed: int | np.random.Generator | None = None,
             **kwargs) -> Sequence:
    """A sequence of dataset `name` from a seed (kwargs go to its generator, e.g. n=)."""
    if name not in GENERATORS:
        raise ValueError(f'unknown dataset {name!r}; choose from {", ".join(GENERATORS)}')
    if name in ('cut-1', 'cut-2'):
        kwargs.pop('n', None)  # a cut has as many items as it has
    elif name == 'metric-cut':
        kwargs.pop('n', None)
    seq = GENERATORS[name](seed, **kwargs)
    if isinstance(seed, (int, np.integer)):
        seq.meta['seed'] = int(seed)
    return seq
