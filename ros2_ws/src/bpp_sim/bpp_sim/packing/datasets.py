"""Box sequences from a seed: RS-125, the AAAI 2021 sets (RS, CUT-1, CUT-2), metric cuts.

- `rs125`: 10x10x10 bin, edges drawn uniformly from 1..5 (125 types), PCT's setting-1 data.
- `aaai-rs`: 10x10x10, edges 2..5 (64 types), uniform.
"""

from __future__ import annotations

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


GENERATORS = {'rs125': rs125, 'aaai-rs': aaai_rs}


def generate(name: str, seed: int | np.random.Generator | None = None,
             **kwargs) -> Sequence:
    """A sequence of dataset `name` from a seed."""
    if name not in GENERATORS:
        raise ValueError(f'unknown dataset {name!r}; choose from {", ".join(GENERATORS)}')
    return GENERATORS[name](seed, **kwargs)
