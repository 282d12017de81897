"""Container geometry: the grid a container is planned on, and its heightmap.

Internal units are grid cells. A metric container (cell_size set) maps metres to cells: the
container is rounded *down* to whole cells and boxes *up*, so a placement planned on the grid
never overlaps or leaves the real container.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

# Slack for float noise when sizes are exact multiples of the cell (0.3 / 0.01 = 29.999...).
_ROUND_EPS = 1e-9


@dataclass(frozen=True)
class ContainerSpec:
    """An L x W grid with height H (cells); cell_size in metres for a metric container."""

    length: int
    width: int
    height: int
    cell_size: float | None = None

    def __post_init__(self) -> None:
        for name in ('length', 'width', 'height'):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f'container {name} must be a positive integer number of '
                                 f'cells, got {value!r}')
        if self.cell_size is not None and not (
                self.cell_size > 0 and math.isfinite(self.cell_size)):
            raise ValueError(f'cell_size must be a positive number of metres, '
                             f'got {self.cell_size!r}')

    @classmethod
    def from_metres(cls, size_m: tuple[float, float, float],
                    cell_size: float = 0.01) -> 'ContainerSpec':
        """A metric container: each side rounded down to whole cells of cell_size metres."""
        cells = [int(math.floor(s / cell_size + _ROUND_EPS)) for s in size_m]
        if min(cells) <= 0:
            raise ValueError(f'container {list(size_m)} m is smaller than one '
                             f'{cell_size} m cell')
        return cls(*cells, cell_size=cell_size)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.length, self.width)

    @property
    def size(self) -> tuple[int, int, int]:
        return (self.length, self.width, self.height)

    @property
    def volume(self) -> int:
        return self.length * self.width * self.height

    def box_cells(self, size: tuple[float, float, float],
                  margin: float = 0.0) -> tuple[int, int, int]:
        """A box size in the container's units -> whole cells (metric sizes rounded up).

        margin (metric only): added to the length and width first, the clearance a real arm
        needs to set a box beside a wall or another box without touching it."""
        if self.cell_size is None:
            if margin:
                raise ValueError('a placement margin needs a metric container (cell_size)')
            return tuple(int(round(s)) for s in size)
        grown = (size[0] + margin, size[1] + margin, size[2])
        return tuple(max(1, int(math.ceil(s / self.cell_size - _ROUND_EPS))) for s in grown)


class HeightMap:
    """The top surface of one container: height (cells) of the highest box over each cell."""

    def __init__(self, spec: ContainerSpec, array: np.ndarray | None = None) -> None:
        self.spec = spec
        if array is None:
            array = np.zeros(spec.shape, dtype=np.int32)
        if array.shape != spec.shape:
            raise ValueError(f'heightmap shape {array.shape} != container {spec.shape}')
        self.array = array

    def drop_height(self, x: int, y: int, dx: int, dy: int) -> int:
        """z a box with footprint (dx, dy) at (x, y) comes to rest at: the max under it."""
        return int(self.array[x:x + dx, y:y + dy].max())

    def place(self, x: int, y: int, dx: int, dy: int, dz: int) -> int:
        """Drop a box and raise the surface under it; returns its bottom z."""
        z = self.drop_height(x, y, dx, dy)
        self.array[x:x + dx, y:y + dy] = z + dz
        return z

    def copy(self) -> 'HeightMap':
        return HeightMap(self.spec, self.array.copy())
