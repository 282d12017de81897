"""Where the containers and the conveyor's pick station are, seen from the UR `base` frame.

The planner works in `base`; the cell gives it the container poses and the pick station as
parameters (the arm node's `n_containers` / `frame_poses`, the bench's defaults here).
Poses are (x, y, z, yaw): the frame's origin in `base` (m) and its turn about base z (rad).

This module is also where the cell's containers stand: `container_origins` is the one
definition of the layout, in bpp_sim's world, and both sides use it: bpp_sim.physics builds its
containers there (and the UR10's pedestal at BASE_IN_WORLD), and `CellLayout.for_cell` turns
the same origins into the planner's poses in `base`.

Default cell (1.2 x 0.8 x 0.8 m inner containers): the robot stands on a pedestal, its `base`
at world (0.0, 0.2, 0.87), yaw 0 (so `base_link` at yaw pi), 0.85 m above the containers'
floors (just above the 0.8 m walls). Container 0 is beside the arm on its +y side, the middle
of its long side 0.25 m from the base axis; container 1, in a cell of two, stands on the -y
side, its mirror image.

**Every container's frame starts in the corner far from the arm.** Its origin is the inner
floor corner on the long side away from the arm, x along the length, y across toward the
arm, z up. The packing core fills a container from its frame's origin (the deepest, then
bottom-left, first), so every container is filled from its far side toward the arm: the
UR10's links clear the arm-side wall only from high above it in the container's corners,
and it reaches the far side low down (docs/arm.md has the measured reachability map).
Container 1 on -y has yaw 0 (origin at world (-0.6, -0.85, 0.02)); container 0 on +y is the
same container turned by pi about the base axis: yaw pi, origin at world (0.6, 1.25, 0.02),
x along world -x, y along world -y. A frame with its origin by the arm (yaw 0 on +y) would
start every episode in a corner the arm cannot reach low down with its links modelled.

The pick station is 0.95 m along base +x, the conveyor belt 0.1 m below the base; it runs
along +x, clear of both containers.

A third container stands behind the arm (on its -x side, centred on the base's y), where the
UR10 reaches only small containers: `container_origins` refuses one it cannot reach.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
import math
import re
from typing import Mapping, Sequence

import numpy as np

from bpp_arm.kinematics import (HOME, inverse_batch, nearest_within_limits, robot_params,
                                tool_down_pose)
from bpp_arm.planning import Obstacle

# Suction cup face along tool0's z (m) of the cell's tool, and the tool's radius (m): a
# cylinder from the flange to the cup face, in the planner's scene and in the simulated cell.
DEFAULT_TCP_OFFSET = 0.10
TOOL_RADIUS = 0.03
# The ready pose's cup face this far (m) above the tallest parcel the container takes.
READY_CLEARANCE = 0.05
# IK branch of the ready pose (kinematics.inverse_batch numbering): elbow up, wrist 2 at
# -pi/2 like HOME. Of the eight it reaches the most of the default container (99.5% of the
# cells x heights, tool down), and as much of its mirror on the -y side; the planner then
# stays on it wherever it can.
READY_BRANCH = 2

# -- the cell's layout, in bpp_sim's world -----------------------------------------------------
# The UR `base` frame in the world: x, y, z (m), yaw (rad).
BASE_IN_WORLD = (0.0, 0.2, 0.87, 0.0)
# Inner size (length along x, width along y, wall height) and wall thickness (m) of the cell's
# containers.
DEFAULT_CONTAINER_SIZE = (1.2, 0.8, 0.8)
DEFAULT_WALL_THICKNESS = 0.02
# From the base axis to the inner face of a container's wall nearest the arm (m).
ARM_TO_CONTAINER = 0.25
# Where the containers stand, in order: beside the arm on +y, its mirror on -y, behind the arm.
# (+x is the conveyor.)
CONTAINER_SLOTS = ('+y, beside the arm', '-y, beside the arm', '-x, behind the arm')
MAX_CONTAINERS = len(CONTAINER_SLOTS)
# A container behind the arm is offered only if the UR10 reaches this share of its cells x
# stack heights x the two yaws, tool down (the ones beside it reach 99.5% at the default size).
MIN_REACH = 0.95
# Grid of `CellLayout.reach` (m).
REACH_CELL = 0.1
# What else the arm can hit, as bpp_sim builds it (bpp_arm.collision's planning scene): the
# pedestal, a cylinder of this radius (m) under the base from the floor (world z = 0) to just
# below the mounting flange; the conveyor belt, a slab of this length upstream of the pick
# station plus CONVEYOR_OVERHANG past it, this width and thickness (m), its surface the pick
# station's.
PEDESTAL_RADIUS = 0.12
PEDESTAL_GAP = 0.005
CONVEYOR_LENGTH = 2.5
CONVEYOR_WIDTH = 0.6
CONVEYOR_OVERHANG = 0.15
CONVEYOR_THICKNESS = 0.04


def pose_matrix(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """4x4 transform of a frame at (x, y, z) turned by yaw about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:3, 3] = (x, y, z)
    return t


def _in_base(x: float, y: float, z: float, yaw: float = 0.0
             ) -> tuple[float, float, float, float]:
    """A pose (x, y, z, yaw) in the world -> the same pose in `base` (BASE_IN_WORLD)."""
    bx, by, bz, byaw = BASE_IN_WORLD
    dx, dy = x - bx, y - by
    c, s = math.cos(byaw), math.sin(byaw)
    return (c * dx + s * dy, c * dy - s * dx, z - bz, yaw - byaw)


def _slot_frame(slot: int, size: tuple[float, float, float], wall_thickness: float
                ) -> tuple[float, float, float, float]:
    """World pose (x, y, z, yaw) of the frame of a container in slot `slot`: its origin the
    inner floor corner on the side away from the arm (the floor slab on the ground, z = the
    wall thickness), x along its length, y toward the arm."""
    length, width, _ = size
    bx, by, _, _ = BASE_IN_WORLD
    if slot == 0:      # beside the arm on +y, its long side's middle facing the base
        return (bx + length / 2, by + ARM_TO_CONTAINER + width, wall_thickness, math.pi)
    if slot == 1:      # the mirror of slot 0 on -y
        return (bx - length / 2, by - ARM_TO_CONTAINER - width, wall_thickness, 0.0)
    # behind the arm on -x, its short side's middle facing the base, x toward the arm
    return (bx - ARM_TO_CONTAINER - length, by - width / 2, wall_thickness, 0.0)


def _outer_footprint(frame: tuple[float, float, float, float],
                     size: tuple[float, float, float], wall_thickness: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) world xy of the box around a container's outer walls."""
    t = wall_thickness
    corners = np.array([[-t, -t, 0.0, 1.0], [size[0] + t, -t, 0.0, 1.0],
                        [size[0] + t, size[1] + t, 0.0, 1.0], [-t, size[1] + t, 0.0, 1.0]])
    xy = (corners @ pose_matrix(*frame).T)[:, :2]
    return xy.min(axis=0), xy.max(axis=0)


def _fmt_size(size: Sequence[float]) -> str:
    return ' x '.join(f'{v:g}' for v in size)


@lru_cache(maxsize=64)
def _frames(n: int, size: tuple[float, float, float], wall_thickness: float
            ) -> tuple[tuple[float, float, float, float], ...]:
    if n < 1:
        raise ValueError(f'n_containers must be >= 1, got {n}')
    if n > MAX_CONTAINERS:
        raise ValueError(
            f'n_containers={n}: the cell has places for {MAX_CONTAINERS} containers around its '
            f'one UR10 ({"; ".join(CONTAINER_SLOTS)}; the conveyor takes its +x side). Use at '
            f'most {MAX_CONTAINERS}.')
    if not all(math.isfinite(v) and v > 0 for v in size) or not wall_thickness > 0:
        raise ValueError(f'container size {list(size)} and wall thickness {wall_thickness} '
                         f'must be > 0 m')
    origins = tuple(_slot_frame(k, size, wall_thickness) for k in range(n))
    for k in range(2, n):
        # Beside the arm any size is offered (as container 0 always was); behind it only
        # what the UR10 reaches.
        poses = tuple(_in_base(*o) for o in origins)
        reach = CellLayout(container_size=size, container_poses=poses,
                           wall_thickness=wall_thickness).reach(k)
        if reach < MIN_REACH:
            raise ValueError(
                f'n_containers={n}: container {k} ({CONTAINER_SLOTS[k]}) would be out of the '
                f'UR10\'s reach: at {_fmt_size(size)} m inner its IK reaches '
                f'{100 * reach:.0f}% of its cells x stack heights (at least '
                f'{100 * MIN_REACH:.0f}% needed). Use at most {k} containers of this size, or '
                f'smaller containers (0.6 x 0.4 x 0.4 m reach 100% in all three places).')
    for k in range(n):
        lo_k, hi_k = _outer_footprint(origins[k], size, wall_thickness)
        for j in range(k):
            lo_j, hi_j = _outer_footprint(origins[j], size, wall_thickness)
            if np.all(np.minimum(hi_k, hi_j) > np.maximum(lo_k, lo_j)):
                raise ValueError(
                    f'n_containers={n}: container {k} ({CONTAINER_SLOTS[k]}) would overlap '
                    f'container {j} at {_fmt_size(size)} m inner (walls '
                    f'{wall_thickness:g} m). Use at most {k} containers of this size, or '
                    f'smaller containers (0.6 x 0.4 x 0.4 m fit all three places).')
    return origins


def move_cell(arm_to_container: float | None = None, base_raise: float = 0.0) -> None:
    """Another cell layout for an experiment (what a layout costs; tests/bench_packable.py's
    --arm-to-container and --base-raise): the arm-side wall of each container
    `arm_to_container` from the base axis (m; ARM_TO_CONTAINER), the base `base_raise` higher
    (m; BASE_IN_WORLD, the pick station with it). Every layout built after it in this process
    uses it."""
    global ARM_TO_CONTAINER, BASE_IN_WORLD
    if arm_to_container is not None:
        if not math.isfinite(arm_to_container) or arm_to_container <= 0:
            raise ValueError(f'arm_to_container must be a distance > 0 m, got '
                             f'{arm_to_container}')
        ARM_TO_CONTAINER = float(arm_to_container)
    if not math.isfinite(base_raise):
        raise ValueError(f'base_raise must be a finite height (m), got {base_raise}')
    x, y, z, yaw = BASE_IN_WORLD
    BASE_IN_WORLD = (x, y, z + float(base_raise), yaw)
    _frames.cache_clear()


def container_frames_world(n_containers: int = 1,
                           container_size: Sequence[float] = DEFAULT_CONTAINER_SIZE,
                           wall_thickness: float = DEFAULT_WALL_THICKNESS
                           ) -> tuple[tuple[float, float, float, float], ...]:
    """The cell's layout: each container's frame in bpp_sim's world, (x, y, z, yaw), container
    0 first. The origin is the inner floor corner on the side away from the arm, x along the
    container's length, y toward the arm (module docstring: why).

    One and two containers stand beside the arm whatever their size; a third stands behind it
    and must be in the UR10's reach (MIN_REACH). Raises ValueError, saying why and what to do,
    for more containers than places, a container out of reach or containers that overlap.
    """
    size = tuple(float(v) for v in container_size)
    if len(size) != 3:
        raise ValueError(f'container_size needs 3 numbers (length, width, height in m), got '
                         f'{list(container_size)}')
    return _frames(int(n_containers), size, float(wall_thickness))


def container_origins(n_containers: int = 1,
                      container_size: Sequence[float] = DEFAULT_CONTAINER_SIZE,
                      wall_thickness: float = DEFAULT_WALL_THICKNESS
                      ) -> tuple[tuple[float, float, float], ...]:
    """World position (m) of each container frame's origin (`container_frames_world` without
    the yaw)."""
    return tuple(f[:3] for f in container_frames_world(n_containers, container_size,
                                                       wall_thickness))


def container_poses_in_base(n_containers: int = 1,
                            container_size: Sequence[float] = DEFAULT_CONTAINER_SIZE,
                            wall_thickness: float = DEFAULT_WALL_THICKNESS
                            ) -> tuple[tuple[float, float, float, float], ...]:
    """`container_frames_world` as container frame poses (x, y, z, yaw) in `base`."""
    return tuple(_in_base(*o) for o in container_frames_world(n_containers, container_size,
                                                              wall_thickness))


def world_pose_in_base() -> tuple[float, float, float, float]:
    """The `world` frame's pose (x, y, z, yaw) in `base`."""
    return _in_base(0.0, 0.0, 0.0, 0.0)


def container_frame_index(frame_id: str) -> int | None:
    """k for a frame named `container_k`, else None."""
    m = re.fullmatch(r'container_(\d+)', frame_id or '')
    return int(m.group(1)) if m else None


def container_frames(frames: Mapping[str, Sequence[float]]
                     ) -> tuple[tuple[float, float, float, float], ...]:
    """The container poses of a frame table (frame id -> x, y, z, yaw in base), container_0
    first: the table's container frames must be container_0 .. container_{N-1}."""
    ks = sorted(k for k in map(container_frame_index, frames) if k is not None)
    if ks != list(range(len(ks))) or not ks:
        named = [f for f in frames if container_frame_index(f) is not None]
        raise ValueError(f'the container frames must be container_0 .. container_<N-1>, one per '
                         f'container; got {named or "none"}')
    return tuple(tuple(float(v) for v in frames[f'container_{k}']) for k in ks)


def _default_poses() -> tuple[tuple[float, float, float, float], ...]:
    return container_poses_in_base(1)


@dataclass(frozen=True)
class CellLayout:
    """The containers and the pick station in the UR `base` frame.

    Container k's frame is `container_k` (inner floor corner, x along its length); every
    method about a container takes its index (default 0). `CellLayout.for_cell(n)` is the
    cell's own layout of n containers; the default is its one container.
    """

    # Inner size of each container (m): length along container x, width along y, wall height.
    container_size: tuple[float, float, float] = DEFAULT_CONTAINER_SIZE
    # Every container's frame in base: (x, y, z, yaw) per container, container 0 first.
    container_poses: tuple[tuple[float, float, float, float], ...] = field(
        default_factory=_default_poses)
    # The conveyor belt's surface at the pick station in base (a parcel's bottom centre there).
    pick_station: tuple[float, float, float] = (0.95, 0.0, -0.10)
    # The parcels' yaw on the conveyor, about base z (rad).
    pick_yaw: float = 0.0
    tcp_offset: float = DEFAULT_TCP_OFFSET
    # The containers' wall thickness (m): their outer footprint is the inner one plus this.
    wall_thickness: float = DEFAULT_WALL_THICKNESS

    def __post_init__(self) -> None:
        poses = np.asarray(self.container_poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 4 or len(poses) < 1 \
                or not np.all(np.isfinite(poses)):
            raise ValueError(f'container_poses needs (x, y, z, yaw) for each of at least one '
                             f'container, got {self.container_poses!r}')
        size = tuple(float(v) for v in self.container_size)
        if len(size) != 3 or not all(v > 0 for v in size):
            raise ValueError(f'container_size needs 3 sizes > 0 m, got {self.container_size!r}')
        object.__setattr__(self, 'container_poses',
                           tuple(tuple(float(v) for v in p) for p in self.container_poses))
        object.__setattr__(self, 'container_size', size)

    @classmethod
    def for_cell(cls, n_containers: int = 1,
                 container_size: Sequence[float] = DEFAULT_CONTAINER_SIZE,
                 wall_thickness: float = DEFAULT_WALL_THICKNESS, **fields) -> CellLayout:
        """The cell's layout of n containers (`container_origins`), seen from `base`."""
        return cls(container_size=tuple(float(v) for v in container_size),
                   container_poses=container_poses_in_base(n_containers, container_size,
                                                           wall_thickness),
                   wall_thickness=float(wall_thickness), **fields)

    @property
    def n_containers(self) -> int:
        return len(self.container_poses)

    @property
    def floor_z(self) -> float:
        """The cell floor's z in base (bpp_sim's world z = 0)."""
        return float(world_pose_in_base()[2])

    @property
    def pedestal(self) -> tuple[float, float, float, float]:
        """The pedestal in base: axis x, y, radius, top z (m)."""
        return (0.0, 0.0, PEDESTAL_RADIUS, -PEDESTAL_GAP)

    @property
    def conveyor_box(self) -> tuple[float, float, float, float, float, float]:
        """The conveyor belt as a box in base: centre x, y, z and half extents (m). The belt
        runs along base +x from the pick station (bpp_sim.physics.conveyor)."""
        sx, sy, sz = self.pick_station
        half_x = CONVEYOR_LENGTH / 2 + CONVEYOR_OVERHANG
        return (sx + CONVEYOR_LENGTH / 2 - CONVEYOR_OVERHANG, sy, sz - CONVEYOR_THICKNESS / 2,
                half_x, CONVEYOR_WIDTH / 2, CONVEYOR_THICKNESS / 2)

    @property
    def container_pose(self) -> tuple[float, float, float, float]:
        """Container 0's pose in base."""
        return self.container_poses[0]

    def _index(self, container: int) -> int:
        k = int(container)
        if not 0 <= k < self.n_containers:
            raise ValueError(f'container {container} does not exist (the layout has '
                             f'{self.n_containers})')
        return k

    def base_from_container(self, container: int = 0) -> np.ndarray:
        return pose_matrix(*self.container_poses[self._index(container)])

    def container_to_base(self, points: np.ndarray, container: int = 0) -> np.ndarray:
        """Points (..., 3) in container `container`'s frame -> base."""
        t = self.base_from_container(container)
        return np.asarray(points, float) @ t[:3, :3].T + t[:3, 3]

    def place_tcp(self, centre: np.ndarray, height: float, container: int = 0) -> np.ndarray:
        """TCP (top-face centre) in base for a box centre in the container's frame."""
        top = np.asarray(centre, float) + np.array([0.0, 0.0, height / 2.0])
        return self.container_to_base(top, container)

    def place_yaw(self, yaw_in_container: float, container: int = 0) -> float:
        return float(yaw_in_container + self.container_poses[self._index(container)][3])

    def pick_tcp(self, height: float) -> np.ndarray:
        """TCP in base over a parcel of this height waiting at the pick station."""
        return np.asarray(self.pick_station, float) + np.array([0.0, 0.0, height])

    def wall_top_z(self, container: int = 0) -> float:
        return float(self.container_poses[self._index(container)][2] + self.container_size[2])

    def obstacle_top_z(self, heightmap_m: np.ndarray | None = None, container: int = 0
                       ) -> float:
        """Highest wall or stack top (base z) of a container (its heightmap in m, if given)."""
        stack = float(np.max(heightmap_m)) if heightmap_m is not None and np.size(heightmap_m) \
            else 0.0
        return float(self.container_poses[self._index(container)][2]
                     + max(self.container_size[2], stack))

    def footprint(self, container: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) xy corners in base of the axis-aligned box around the container's outer
        walls."""
        length, width, _ = self.container_size
        t = self.wall_thickness
        corners = np.array([[-t, -t, 0.0], [length + t, -t, 0.0], [length + t, width + t, 0.0],
                            [-t, width + t, 0.0]])
        xy = self.container_to_base(corners, container)[:, :2]
        return xy.min(axis=0), xy.max(axis=0)

    def obstacles(self, heightmaps: Sequence[np.ndarray | None] | None = None
                  ) -> tuple[Obstacle, ...]:
        """Every container as an obstacle for the transfer: its outer footprint, topped by its
        walls or its stack (heightmaps[k], m above its floor, when given)."""
        out = []
        for k in range(self.n_containers):
            hm = heightmaps[k] if heightmaps is not None and k < len(heightmaps) else None
            lo, hi = self.footprint(k)
            out.append(Obstacle((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])),
                                self.obstacle_top_z(hm, k), f'container_{k}'))
        return tuple(out)

    def transfer_obstacles(self, container: int | None,
                           heightmaps: Sequence[np.ndarray | None] | None = None
                           ) -> tuple[float, tuple[Obstacle, ...]]:
        """What a transfer into `container` must clear: (obstacle_top_z, obstacles) for
        plan_pick_and_place. The whole transfer clears the walls (or stack) of the container it
        goes into; over any other container it passes, that one's. container None (a place
        not in a container frame): every container's top, all the way."""
        obstacles = self.obstacles(heightmaps)
        if container is None:
            return max(o.top_z for o in obstacles), obstacles
        return obstacles[self._index(container)].top_z, obstacles

    def container_at(self, point: np.ndarray) -> int | None:
        """The container whose inner footprint holds this base point (x, y), if any."""
        p = np.asarray(point, float)
        length, width, _ = self.container_size
        for k in range(self.n_containers):
            t = np.linalg.inv(self.base_from_container(k))
            local = t[:2, :2] @ p[:2] + t[:2, 3]
            if 0.0 <= local[0] <= length and 0.0 <= local[1] <= width:
                return k
        return None

    def frames(self) -> dict[str, tuple[float, float, float, float]]:
        """The frames a goal may be stamped in besides base: container_0 .. container_{N-1}
        and bpp_sim's `world`, each as its pose (x, y, z, yaw) in base."""
        frames = {f'container_{k}': pose for k, pose in enumerate(self.container_poses)}
        frames['world'] = world_pose_in_base()
        return frames

    def ready_q(self, robot: str = 'ur10', height: float | None = None) -> np.ndarray:
        """Joint positions with the TCP `height` above the pick station, tool down: where each
        cycle starts and ends (the arm waits there for the next parcel). Default: the
        container's height and READY_CLEARANCE above the belt, so the tool waits clear of the
        tallest parcel the cell can pack when it rides into the station."""
        if height is None:
            height = self.container_size[2] + READY_CLEARANCE
        tcp = np.asarray(self.pick_station, float) + np.array([0.0, 0.0, height])
        pose = tool_down_pose(tcp, self.pick_yaw)
        pose[:3, 3] = tcp - self.tcp_offset * pose[:3, 2]
        sols, valid = inverse_batch(pose[None], robot)
        q = nearest_within_limits(sols[0, READY_BRANCH], HOME, robot) \
            if valid[0, READY_BRANCH] else None
        if q is None:
            raise ValueError(f'the ready pose, the TCP {height:.2f} m above the pick station '
                             f'{self.pick_station}, is out of reach')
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

    def reachable(self, container: int = 0, cell: float = REACH_CELL, robot: str = 'ur10',
                  yaws: Sequence[float] = (0.0, math.pi / 2), branch: int | None = None
                  ) -> np.ndarray:
        """Which place poses of the container have an IK solution within the joint limits:
        (len(yaws) * P,) bool over its workspace_points(cell) (tool down, the box's yaw in the
        container frame from yaws, P points per yaw). branch: that IK branch only."""
        points = self.container_to_base(self.workspace_points(cell), container)
        p = robot_params(robot)
        lower, upper = p.lower(), p.upper()
        reached = []
        for yaw in yaws:
            poses = np.repeat(tool_down_pose(np.zeros(3), self.place_yaw(yaw, container))[None],
                              len(points), axis=0)
            poses[:, :3, 3] = points - self.tcp_offset * poses[:, :3, 2]
            sols, valid = inverse_batch(poses, robot, branch=branch)
            # Angles are in (-pi, pi], inside every joint's range but possibly the elbow's edge.
            fits = valid & np.all((sols >= lower) & (sols <= upper), axis=2)
            reached.append(fits.any(axis=1))
        return np.concatenate(reached)

    def reach(self, container: int = 0, cell: float = REACH_CELL, robot: str = 'ur10') -> float:
        """Share of the container's cells x stack heights x yaws 0, pi/2 in IK reach."""
        return float(self.reachable(container, cell, robot).mean())
