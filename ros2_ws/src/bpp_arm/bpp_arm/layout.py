"""Where the container and the conveyor's pick station are, seen from the UR `base` frame.

The planner works in `base`; the cell gives it the container pose and the pick station as
parameters (the arm node's `container_pose` / `pick_station`, the bench's defaults here).
Poses are (x, y, z, yaw): the frame's origin in `base` (m) and its turn about base z (rad).

Default cell (matches bpp_sim's default container, 1.2 x 0.8 x 0.8 m inner): the robot stands on
a pedestal 0.25 m outside the middle of the container's long side (container y = 0), its base
0.85 m above the container floor (just above the 0.8 m walls), base axes parallel to the
container's; the pick station is 0.95 m along base +x, the conveyor belt 0.1 m below the base.
In bpp_sim's world (container 0 inner floor corner at (-0.6, 0.45, 0.02)) that puts `base` at
world (0.0, 0.2, 0.87), yaw 0 (so `base_link` at yaw pi).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from bpp_arm.kinematics import HOME, inverse_batch, nearest_within_limits, tool_down_pose

# Suction cup face along tool0's z (m) of the cell's tool.
DEFAULT_TCP_OFFSET = 0.10
# IK branch of the ready pose (kinematics.inverse_batch numbering): elbow up, wrist 2 at
# -pi/2 like HOME. Of the eight it reaches the most of the default container (99.5% of the
# cells x heights, tool down); the planner then stays on it wherever it can.
READY_BRANCH = 2


def pose_matrix(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """4x4 transform of a frame at (x, y, z) turned by yaw about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:3, 3] = (x, y, z)
    return t


@dataclass(frozen=True)
class CellLayout:
    """The container and the pick station in the UR `base` frame."""

    # Inner size of the container (m): length along container x, width along y, wall height.
    container_size: tuple[float, float, float] = (1.2, 0.8, 0.8)
    # Container frame (inner floor corner, x along the length) in base: x, y, z, yaw.
    container_pose: tuple[float, float, float, float] = (-0.6, 0.25, -0.85, 0.0)
    # The conveyor belt's surface at the pick station in base (a parcel's bottom centre there).
    pick_station: tuple[float, float, float] = (0.95, 0.0, -0.10)
    # The parcels' yaw on the conveyor, about base z (rad).
    pick_yaw: float = 0.0
    tcp_offset: float = DEFAULT_TCP_OFFSET

    def base_from_container(self) -> np.ndarray:
        return pose_matrix(*self.container_pose)

    def container_to_base(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the container frame -> base."""
        t = self.base_from_container()
        return np.asarray(points, float) @ t[:3, :3].T + t[:3, 3]

    def place_tcp(self, centre: np.ndarray, height: float) -> np.ndarray:
        """TCP (top-face centre) in base for a box centre in the container frame."""
        top = np.asarray(centre, float) + np.array([0.0, 0.0, height / 2.0])
        return self.container_to_base(top)

    def place_yaw(self, yaw_in_container: float) -> float:
        return float(yaw_in_container + self.container_pose[3])

    def pick_tcp(self, height: float) -> np.ndarray:
        """TCP in base over a parcel of this height waiting at the pick station."""
        return np.asarray(self.pick_station, float) + np.array([0.0, 0.0, height])

    def wall_top_z(self) -> float:
        return float(self.container_pose[2] + self.container_size[2])

    def obstacle_top_z(self, heightmap_m: np.ndarray | None = None) -> float:
        """Highest wall or stack top (base z) the transfer passes over."""
        stack = float(np.max(heightmap_m)) if heightmap_m is not None and np.size(heightmap_m) \
            else 0.0
        return float(self.container_pose[2] + max(self.container_size[2], stack))

    def ready_q(self, robot: str = 'ur10', height: float = 0.25) -> np.ndarray:
        """Joint positions with the TCP `height` above the pick station, tool down: where each
        cycle starts and ends (the arm waits there for the next parcel)."""
        tcp = np.asarray(self.pick_station, float) + np.array([0.0, 0.0, height])
        pose = tool_down_pose(tcp, self.pick_yaw)
        pose[:3, 3] = tcp - self.tcp_offset * pose[:3, 2]
        sols, valid = inverse_batch(pose[None], robot)
        q = nearest_within_limits(sols[0, READY_BRANCH], HOME, robot) \
            if valid[0, READY_BRANCH] else None
        if q is None:
            raise ValueError(f'the pick station {self.pick_station} is out of reach')
        return q

    def workspace_points(self, cell: float = 0.1) -> np.ndarray:
        """Top-face centres (container frame) of every cell of the container at every stack
        height that fits: cell centres in x, y; tops at cell, 2 cell, ... up to the wall."""
        length, width, height = self.container_size
        xs = np.arange(cell / 2, length, cell)
        ys = np.arange(cell / 2, width, cell)
        zs = np.arange(1, int(math.floor(height / cell + 1e-9)) + 1) * cell
        grid = np.stack(np.meshgrid(xs, ys, zs, indexing='ij'), axis=-1)
        return grid.reshape(-1, 3)
