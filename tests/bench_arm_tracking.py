"""How well the simulated UR10 follows its pick-and-place plan for one tall parcel placed at
four spots of the default container (the far and near corners along the arm-side wall, the
far wall, the middle), with the arm's links as ghosts (as the cell node runs it) and
colliding. Prints the largest joint tracking error of each and the outcome.

    source env.sh && python3 tests/bench_arm_tracking.py

Not a test (no assertions): a measurement, as found by `make demo` (p27 arm_failed at the
container's far corner on the arm's side). No rclpy, no DDS.
"""

from __future__ import annotations

import numpy as np

from bpp_arm import layout as layout_mod, planning
from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.parcels import ParcelSpec

SIZE, MASS = (0.17, 0.16, 0.32), 1.427           # the demo's p27
SPOTS = {                                          # box centre in container_0 (m), yaw
    'far x, arm-side wall (demo p27)': ((1.10, 0.095, 0.16), np.pi / 2),
    'near x, arm-side wall': ((0.10, 0.095, 0.16), np.pi / 2),
    'far x, far wall': ((1.10, 0.70, 0.16), np.pi / 2),
    'middle': ((0.60, 0.40, 0.16), np.pi / 2),
}


def run(arm_collisions: bool) -> None:
    print(f'arm links {"collide" if arm_collisions else "are ghosts (the cell node default)"}:')
    cell = Cell(CellConfig(with_arm=True, arm_collisions=arm_collisions))
    layout = layout_mod.CellLayout()
    config = planning.PickPlaceConfig(tcp_offset=layout.tcp_offset)
    try:
        for k, (name, (centre, yaw)) in enumerate(SPOTS.items()):
            q0 = layout.ready_q()
            cell.arm.reset_joints(q0)
            box_id = f'p{k}'
            cell.spawn_at_pick(ParcelSpec.from_size(box_id, SIZE, MASS))
            cell.step(0.1)
            c = np.array(centre)
            plan = planning.plan_pick_and_place(
                layout.pick_tcp(SIZE[2]), layout.place_tcp(c, SIZE[2] + 0.01),
                layout.place_yaw(yaw), box_height=SIZE[2],
                obstacle_top_z=layout.obstacle_top_z(), q_start=q0, config=config)
            report = cell.execute_plan(box_id, plan, 0, c, yaw)
            status = cell.outcomes().get(box_id, {}).get('status')
            print(f'  {name:32s} max tracking error {report["max_tracking_error"]:.3f} rad, '
                  f'grasped {report["grasped"]}, {status}')
            if box_id in cell.parcels:
                cell.remove_parcel(box_id)
    finally:
        cell.close()


def main() -> None:
    run(arm_collisions=False)
    run(arm_collisions=True)


if __name__ == '__main__':
    main()
