"""What the planner sees of each container: one observer for the physics env and the agent node.

Each new depth image's heightmap (bpp_sim.physics.heightmap.heightmap_from_depth) becomes the
observed heights the candidates are computed from: blind cells keep the camera's own earlier
view of them where nothing can have changed since (`remembered_blind`, given where the latest
placement was expected to change the view), and the heights are rounded to whole cells. The
direct-mode physics env and the agent node of the graph both observe through this class, so
the same scene gives the same candidates in both. No ROS here.
"""

from __future__ import annotations

import math

import numpy as np

from bpp_sim.physics.heightmap import ObservedHeightmap, remembered_blind

HEIGHT_ROUNDING = ('nearest', 'up')
# With 'up', observed heights within this much (m) above a cell boundary still round down to
# it: the camera sees a 0.2 m box top at 0.2003 m, which must not become a whole cell higher.
CELL_ROUND_SLACK = 0.003


def release_reach_cells(cell_size: float, corner_push: float, release_slack: float) -> int:
    """How far (cells) a released box the camera sees move may have gone into hidden cells: the
    release's slack (its lean plus its sideways slide), not a whole box."""
    return int(math.ceil((corner_push + release_slack) / cell_size))


class HeightmapObserver:
    """Observed heights per container (metres and cells) from one depth heightmap at a time."""

    def __init__(self, n_containers: int, grid_shape: tuple[int, int], cell_size: float,
                 max_cells: int, reach_cells: int, edge_cells: int = 1,
                 remember_blind: bool = True, height_rounding: str = 'nearest',
                 top_slack_cells: int = 0) -> None:
        """top_slack_cells: how much lower than planned a new box's top may be seen where it
        stands as planned: the level tolerance the candidates were judged with (a box on a
        step that small rests on the high part and may tilt onto the low one)."""
        if height_rounding not in HEIGHT_ROUNDING:
            raise ValueError(f'height_rounding must be one of {HEIGHT_ROUNDING}, '
                             f'got {height_rounding!r}')
        if n_containers < 1 or cell_size <= 0 or max_cells < 1 or reach_cells < 0 \
                or top_slack_cells < 0:
            raise ValueError(f'bad observer: {n_containers} containers, cell {cell_size} m, '
                             f'{max_cells} cells high, reach {reach_cells} cells')
        self.n, self.shape = int(n_containers), tuple(int(s) for s in grid_shape)
        self.cell_size, self.max_cells = float(cell_size), int(max_cells)
        self.reach_cells, self.edge_cells = int(reach_cells), max(1, int(edge_cells))
        self.remember_blind, self.height_rounding = bool(remember_blind), height_rounding
        self.top_slack_m = float(top_slack_cells) * self.cell_size
        self.reset()

    def reset(self) -> None:
        """A new episode: nothing seen yet."""
        self.observed_m = np.zeros((self.n, *self.shape), dtype=np.float32)
        self.cells = np.zeros((self.n, *self.shape), dtype=np.int32)
        self.seen = np.zeros((self.n, *self.shape), dtype=bool)   # in the latest view
        # Cells the latest view saw partly lower than their height (a box edge covering them in
        # part): the only cells a footprint may snap onto (candidates.snap_positions).
        self.partial = np.zeros((self.n, *self.shape), dtype=bool)
        self.occluded = np.zeros(self.n, dtype=np.int64)
        self._remembered: set[int] = set()   # containers observed once: memory exists
        self._expected: dict[int, tuple[np.ndarray, float, int]] = {}

    def clear(self, container: int) -> None:
        """An empty container in this slot (the full one was changed): nothing seen of it."""
        c = container
        self.observed_m[c], self.cells[c], self.seen[c], self.occluded[c] = 0.0, 0, False, 0
        self.partial[c] = False
        self._remembered.discard(c)
        self._expected.pop(c, None)

    def expect(self, container: int, x: int, y: int, dx: int, dy: int, top_m: float) -> None:
        """A box is about to be placed on cells [x, x+dx) x [y, y+dy), its top at top_m: the
        next view may show it there, within the release's reach."""
        grow = self.reach_cells
        mask = np.zeros(self.shape, dtype=bool)
        mask[max(x - grow, 0):x + dx + grow, max(y - grow, 0):y + dy + grow] = True
        footprint = np.zeros(self.shape, dtype=bool)
        footprint[x:x + dx, y:y + dy] = True
        self._expected[container] = (mask, float(top_m), int(dx) * int(dy), footprint)

    def update(self, container: int, observed: ObservedHeightmap) -> np.ndarray:
        """Take a new view of a container; returns its observed heights in cells (int32)."""
        c = container
        heights = observed.heights
        if self.remember_blind and c in self._remembered:
            expected, top, n_cells, footprint = self._expected.pop(c, (None, 0.0, 0, None))
            heights = remembered_blind(observed, self.observed_m[c], self.seen[c], expected,
                                       top, n_cells, self.cell_size, self.reach_cells,
                                       self.edge_cells, footprint=footprint,
                                       top_slack=self.top_slack_m)
        else:
            self._expected.pop(c, None)
        self._remembered.add(c)
        self.seen[c] = observed.seen
        self.partial[c] = observed.seen if observed.partial is None else observed.partial
        self.observed_m[c] = heights
        self.occluded[c] = observed.occluded_cells
        if self.height_rounding == 'nearest':
            cells = np.rint(heights / self.cell_size)
        else:
            cells = np.ceil((heights - CELL_ROUND_SLACK) / self.cell_size)
        self.cells[c] = np.clip(cells, 0, self.max_cells).astype(np.int32)
        return self.cells[c]
