"""Open containers (a floor slab and four walls) in the world.

The container frame (docs/architecture.md) has its origin at the inner floor corner, x along the
length, y along the width, z up. A container stands at `origin` turned by `yaw` about the
world's z (bpp_arm.layout's cell: yaw 0 or pi, so its walls stay along the world's axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from bpp_sim.physics.transforms import quat_from_yaw, quat_multiply
from bpp_sim.physics.world import World


@dataclass(frozen=True)
class ContainerGeometry:
    """Inner size (m) of an open container and where its inner floor corner is in the world."""

    length: float = 1.2
    width: float = 0.8
    height: float = 0.8
    wall_thickness: float = 0.02
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # The frame's turn about the world z (rad).
    yaw: float = 0.0
    friction: float = 0.5
    rgba: tuple[float, float, float, float] = (0.18, 0.55, 0.25, 1.0)

    def __post_init__(self) -> None:
        for name in ('length', 'width', 'height', 'wall_thickness'):
            if not getattr(self, name) > 0:
                raise ValueError(f'container {name} must be > 0 m, got {getattr(self, name)}')

    @property
    def origin_array(self) -> np.ndarray:
        return np.asarray(self.origin, dtype=float)

    @property
    def rotation(self) -> np.ndarray:
        """3x3 rotation of the container frame in the world."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    @property
    def centre_world(self) -> np.ndarray:
        """World position of the centre of the inner floor."""
        return self.to_world(np.array([self.length / 2, self.width / 2, 0.0]))

    def world_from_container(self) -> np.ndarray:
        """4x4 pose of the container frame in the world."""
        t = np.eye(4)
        t[:3, :3] = self.rotation
        t[:3, 3] = self.origin_array
        return t

    def to_container(self, points_world: np.ndarray) -> np.ndarray:
        return (np.asarray(points_world, dtype=float) - self.origin_array) @ self.rotation

    def to_world(self, points_container: np.ndarray) -> np.ndarray:
        return np.asarray(points_container, dtype=float) @ self.rotation.T + self.origin_array

    def quat_to_container(self, quats_world: np.ndarray) -> np.ndarray:
        """Orientations (..., 4) xyzw in the world -> in the container frame."""
        return quat_multiply(quat_from_yaw(-self.yaw), quats_world)

    def quat_to_world(self, quats_container: np.ndarray) -> np.ndarray:
        """Orientations (..., 4) xyzw in the container frame -> in the world."""
        return quat_multiply(quat_from_yaw(self.yaw), quats_container)

    def inside(self, points_container: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which points (N, 3) lie in the inner volume's footprint, at or above its floor."""
        p = np.atleast_2d(points_container)
        in_x = (p[:, 0] >= -margin) & (p[:, 0] <= self.length + margin)
        in_y = (p[:, 1] >= -margin) & (p[:, 1] <= self.width + margin)
        return in_x & in_y & (p[:, 2] >= -margin)


def spawn_container(world: World, geom: ContainerGeometry) -> int:
    """Create the static container body (floor slab under z=0, walls around the inner volume)."""
    t, L, W, H = geom.wall_thickness, geom.length, geom.width, geom.height
    # (half extents, centre in the container frame) of the floor and the four walls.
    parts = [
        ((L / 2 + t, W / 2 + t, t / 2), (L / 2, W / 2, -t / 2)),
        ((t / 2, W / 2 + t, H / 2), (-t / 2, W / 2, H / 2)),
        ((t / 2, W / 2 + t, H / 2), (L + t / 2, W / 2, H / 2)),
        ((L / 2, t / 2, H / 2), (L / 2, -t / 2, H / 2)),
        ((L / 2, t / 2, H / 2), (L / 2, W + t / 2, H / 2)),
    ]
    c = world.client
    halves = [list(h) for h, _ in parts]
    centres = [list(p) for _, p in parts]
    col = pb.createCollisionShapeArray([pb.GEOM_BOX] * len(parts), halfExtents=halves,
                                       collisionFramePositions=centres, physicsClientId=c)
    vis = pb.createVisualShapeArray([pb.GEOM_BOX] * len(parts), halfExtents=halves,
                                    visualFramePositions=centres,
                                    rgbaColors=[list(geom.rgba)] * len(parts),
                                    physicsClientId=c)
    body = pb.createMultiBody(0.0, col, vis, basePosition=list(geom.origin),
                              baseOrientation=quat_from_yaw(geom.yaw).tolist(),
                              physicsClientId=c)
    pb.changeDynamics(body, -1, lateralFriction=geom.friction, physicsClientId=c)
    return body
