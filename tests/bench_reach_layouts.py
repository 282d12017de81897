"""How low the arm reaches in the cell's container for a few layouts: the reachability map
(bpp_arm.reachability.build_map, walls and cell, no stack) of one 1.2 x 0.8 x 0.8 m container
with the container's arm-side wall at several distances from the base axis and the base at
several heights, per IK branch of the map and for their union. Prints, per layout, the share
of the map's 5 cm nodes (and of those at least 10 cm from every wall) reached with the parcel's
top at each height.

    source env.sh && python3 tests/bench_reach_layouts.py

Not a test (no assertions): a measurement. It changes bpp_arm.layout's BASE_IN_WORLD and
ARM_TO_CONTAINER in this process only, and builds every map without the disk cache.
"""

from __future__ import annotations

import numpy as np

import bpp_arm.layout as layout
from bpp_arm.collision import CollisionConfig, PlanningScene
from bpp_arm.reachability import build_map, CHECK_MARGIN

HEIGHTS = np.array([0.05, 0.1, 0.2, 0.3, 0.5, 0.7])
# (arm-side wall from the base axis, base raised by), m; the first is the cell's layout.
LAYOUTS = ((0.25, 0.0), (0.30, 0.0), (0.35, 0.0), (0.25, 0.10), (0.25, -0.10))


def shares(grid: np.ndarray) -> str:
    return ' '.join(f'{h:.2f} m: {100 * (grid <= h + 1e-9).mean():3.0f}%' for h in HEIGHTS)


def main() -> None:
    base0, dist0 = layout.BASE_IN_WORLD, layout.ARM_TO_CONTAINER
    clearance = CollisionConfig().clearance + CHECK_MARGIN   # the agent's check
    try:
        for dist, dz in LAYOUTS:
            layout.ARM_TO_CONTAINER = dist
            layout.BASE_IN_WORLD = (base0[0], base0[1], base0[2] + dz, base0[3])
            layout._frames.cache_clear()
            with PlanningScene(layout.CellLayout.for_cell(1), 'ur10',
                               CollisionConfig(clearance=clearance)) as scene:
                m = build_map(scene, cache=False)
            on_x = np.isclose(np.mod(m.xs / m.cell + 0.5, 1.0), 0.5)
            on_y = np.isclose(np.mod(m.ys / m.cell + 0.5, 1.0), 0.5)
            print(f'arm-side wall {dist:.2f} m from the base axis, base {dz:+.2f} m:')
            for i, b in enumerate(m.branches):
                print(f'  IK branch {b}:  {shares(m.branch_top[0][np.ix_(on_x, on_y)][..., i])}')
            union = m.min_top[0][np.ix_(on_x, on_y)]
            print(f'  either:       {shares(union)}')
            print(f'  either, nodes >= 10 cm from every wall: {shares(union[1:-1, 1:-1])}',
                  flush=True)
    finally:
        layout.BASE_IN_WORLD, layout.ARM_TO_CONTAINER = base0, dist0
        layout._frames.cache_clear()


if __name__ == '__main__':
    main()
