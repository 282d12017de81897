"""How well the simulated UR10 follows its pick-and-place plan for one tall parcel placed at
four spots of container 0 (both corners along the arm-side wall, a corner of the far wall,
the middle), the arm's links colliding as the cell runs them, planned without and with the
planner's collision checks (bpp_arm.collision). Prints the largest joint tracking error, the
outcome and the arm's contacts, or why the planner refused (then nothing moves).

    source env.sh && python3 tests/bench_arm_tracking.py [--ghosts]

--ghosts also runs the unchecked plans with ghost links (an experiment: it hides what a real
arm would hit). Not a test (no assertions): a measurement. No rclpy, no DDS.
"""

from __future__ import annotations

import sys

import numpy as np

from bpp_arm import layout as layout_mod, planning
from bpp_arm.collision import PlanningScene
from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.parcels import ParcelSpec

SIZE, MASS = (0.17, 0.16, 0.32), 1.427           # a tall parcel of the demo's cut
# Box centre in container_0 (m; its frame's origin is the far corner at the conveyor's end, y
# toward the arm), yaw.
SPOTS = {
    'conveyor end, arm-side wall': ((0.10, 0.705, 0.16), np.pi / 2),
    'other end, arm-side wall': ((1.10, 0.705, 0.16), np.pi / 2),
    'conveyor end, far wall': ((0.10, 0.10, 0.16), np.pi / 2),
    'middle': ((0.60, 0.40, 0.16), np.pi / 2),
}


def run(checked: bool, arm_collisions: bool = True) -> None:
    print(f'arm links {"collide" if arm_collisions else "are ghosts"}; planner '
          f'{"with" if checked else "without"} collision checks:')
    cell = Cell(CellConfig(with_arm=True, arm_collisions=arm_collisions))
    layout = layout_mod.CellLayout()
    config = planning.PickPlaceConfig(tcp_offset=layout.tcp_offset)
    scene = PlanningScene(layout) if checked else None
    top, obstacles = layout.transfer_obstacles(0)
    try:
        for k, (name, (centre, yaw)) in enumerate(SPOTS.items()):
            q0 = layout.ready_q()
            cell.arm.reset_joints(q0)
            box_id = f'p{k}'
            cell.spawn_at_pick(ParcelSpec.from_size(box_id, SIZE, MASS))
            cell.step(0.1)
            c = np.array(centre)
            try:
                plan = planning.plan_pick_and_place(
                    layout.pick_tcp(SIZE[2]), layout.place_tcp(c, SIZE[2] + 0.01),
                    layout.place_yaw(yaw), box_height=SIZE[2], obstacle_top_z=top,
                    obstacles=obstacles, parcel_radius=0.5 * float(np.hypot(*SIZE[:2])),
                    q_start=q0, config=config, scene=scene, box_size=SIZE)
            except planning.PlanningError as exc:
                print(f'  {name:24s} not planned, nothing moves: {str(exc)[:160]}')
                cell.remove_parcel(box_id)
                continue
            report = cell.execute_plan(box_id, plan, 0, c, yaw)
            status = cell.outcomes().get(box_id, {}).get('status')
            contacts = sorted(set(report['arm_contacts']))
            print(f'  {name:24s} max tracking error {report["max_tracking_error"]:.3f} rad, '
                  f'grasped {report["grasped"]}, {status}, arm contacts '
                  f'{len(report["arm_contacts"])} {contacts}'
                  + (f' (plan: {plan.variant}, {plan.alternatives_tried} tried before)'
                     if checked else ''))
            if box_id in cell.parcels:
                cell.remove_parcel(box_id)
    finally:
        cell.close()
        if scene is not None:
            scene.close()


def main() -> None:
    if '--ghosts' in sys.argv[1:]:
        run(checked=False, arm_collisions=False)
    run(checked=False)
    run(checked=True)


if __name__ == '__main__':
    main()
