"""What the agent's full plans cost on the heightmaps a run really observed: replays a recorded
graph run (the bag of `bpp demo` or `bpp record`) ROS-free. For every placement the agent
published (/agent/placement), the pick-and-place to it is planned with
bpp_arm.reachability.PlaceChecker on the observed heightmap the agent decided from (the
latest /agent/heightmap/observed before it), as the agent node's refine step plans it. Prints
the planning scene's boxes per stack and the plans' process CPU (min / median / p90 / max).

    source env.sh && python3 tests/bench_plan_replay.py DEMO_DIR/bag [--merge-tolerance M]

Not a test (no assertions): a measurement. No rclpy, no DDS; reads the bag with rosbags. The
container and layout are the cell's defaults (one 1.2 x 0.8 x 0.8 m container): replay a bag
of that cell.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from bpp_arm.collision import CollisionConfig
from bpp_arm.layout import CellLayout
from bpp_arm.planning import PlanningError
from bpp_arm.reachability import CHECK_MARGIN, PlaceChecker
from bpp_sim.ros_conversions import image_msg_to_depth

OBSERVED, PLACEMENT = '/agent/heightmap/observed', '/agent/placement'


def decisions(bag: Path) -> list[tuple[np.ndarray, np.ndarray, tuple, int, int]]:
    """(observed heightmap m, box centre, size as it arrives, yaw index, container) per
    placement, in the order they were published."""
    out, last = [], None
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in (OBSERVED, PLACEMENT)]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == OBSERVED:
                last = image_msg_to_depth(msg)
                continue
            if last is None:
                continue
            q = msg.pose.orientation
            yaw_index = int(abs(math.sin(2 * math.atan2(q.z, q.w))) > 0.5)
            ext = (msg.extents.x, msg.extents.y, msg.extents.z)
            size = (ext[1], ext[0], ext[2]) if yaw_index else ext
            centre = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
            out.append((last, centre, size, yaw_index, int(msg.container_id)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('bag', type=Path, help='the bag directory of a recorded run')
    ap.add_argument('--merge-tolerance', type=float, default=None,
                    help='CollisionConfig.stack_merge_tolerance (m; default its default)')
    args = ap.parse_args()
    # The agent's check: the planner's clearance and the map's margin (PlaceChecker's default).
    config = CollisionConfig(clearance=CollisionConfig().clearance + CHECK_MARGIN)
    if args.merge_tolerance is not None:
        config = replace(config, stack_merge_tolerance=args.merge_tolerance)
    jobs = decisions(args.bag)
    if not jobs:
        raise SystemExit(f'{args.bag}: no {PLACEMENT} after an {OBSERVED} in this bag')
    checker = PlaceChecker(CellLayout.for_cell(1), collision=config)
    cpu, boxes, failed = [], [], 0
    try:
        for heights, centre, size, yaw_index, k in jobs:
            maps = [None] * checker.layout.n_containers
            maps[k] = heights
            c0 = time.process_time()
            try:
                checker.plan(k, centre, size, yaw_index, maps, 0.01)
            except PlanningError:
                failed += 1
            cpu.append(1e3 * (time.process_time() - c0))
            boxes.append(len(checker.scene._stack_boxes.get(k, [])))
    finally:
        checker.close()
    cpu, boxes = np.array(cpu), np.array(boxes)
    print(f'{len(jobs)} placements replayed ({failed} did not plan on replay), merge tolerance '
          f'{config.stack_merge_tolerance} m')
    print(f'stack boxes: min {boxes.min()} / median {np.median(boxes):.0f} / max {boxes.max()}')
    print(f'plan process CPU: min {cpu.min():.1f} / median {np.median(cpu):.1f} / p90 '
          f'{np.percentile(cpu, 90):.1f} / max {cpu.max():.1f} ms')


if __name__ == '__main__':
    main()
