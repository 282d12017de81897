"""The planning scene: collision checks of the UR10's links, the suction tool and the held
parcel against the cell, with PyBullet's own distance queries in a planning client of its own.

The client (`pybullet.connect(DIRECT)`, separate from any simulation) holds the UR10 URDF with
its collision meshes, its `base` frame at the client's origin, so everything here is in the
planner's `base` frame. The scene (`PlanningScene`) is what the arm can hit:

    container_k the floor slab and the four walls of every container of the layout
                (`CellLayout`: inner size, each container's pose, wall thickness)
    stack       the parcels in each container, from its heightmap: runs of equal height
                merged into boxes (cells rounded up to `height_step`)
    conveyor    the belt at the pick station (`CellLayout.conveyor_box`)
    pedestal    the column the arm stands on (`CellLayout.pedestal`)
    floor       the cell's floor (`CellLayout.floor_z`)

Checked bodies: every moving link of the arm (shoulder to wrist 3), the suction tool (a
cylinder from tool0 to the cup face) and the held parcel (a box hanging under the cup), which
is also checked against the arm's own links up to wrist 2 (a wrist swung down beside a wide
parcel). The
whole sampled trajectory is checked with `getClosestPoints` at the clearance, every sample
that moved a joint by more than `max_joint_step` since the last one looked at; the first pair
closer than the clearance is returned as a `Collision` naming the link and the obstacle
(e.g. `forearm_link` and `container_0 wall y- (arm side)`).

The held parcel is checked from the lift to the release: with the clearance in the transfer,
and a `place_slack` smaller on every side with no clearance against the cell (not the stacks)
while it is lifted off the belt and set down into its place (beside its neighbours and on what
is under it, which the packing rules chose).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import pybullet as pb

from bpp_arm.kinematics import JOINT_NAMES, link_frames
from bpp_arm.layout import CellLayout, TOOL_RADIUS

# The arm links that move (base_link stands on the pedestal).
MOVING_LINKS: tuple[str, ...] = ('shoulder_link', 'upper_arm_link', 'forearm_link',
                                 'wrist_1_link', 'wrist_2_link', 'wrist_3_link')
TOOL = 'suction tool'
# Heights (m) up to this in a heightmap are the floor (a depth camera's noise), no stack.
NOISE_FLOOR = 0.015
PARCEL = 'held parcel'
# PyBullet keeps at most this many shapes of a createCollisionShapeArray call and silently
# drops the rest (bullet3 issue 2185: MAX_COMPOUND_COLLISION_SHAPES), so a compound of more
# parts is built as several bodies of at most this many.
MAX_COMPOUND_SHAPES = 16


@dataclass(frozen=True)
class CollisionConfig:
    """What the planner keeps clear, and how finely it looks (SI units)."""

    # Least distance (m) between a link, the tool or the held parcel and the scene.
    clearance: float = 0.01
    # The suction tool: a cylinder of this radius (m) from tool0 to the cup face.
    tool_radius: float = TOOL_RADIUS
    # The held parcel in its last approach is checked this much (m) smaller on every side
    # (it goes down beside its neighbours), with no clearance.
    place_slack: float = 0.015
    # Heights of the stack are rounded up to this step (m), and a box of the stack may cover
    # cells up to stack_merge_tolerance (m) lower than its top (bpp_arm.collision.stack_boxes):
    # a camera's map reads one flat top a few millimetres apart from cell to cell, and each
    # box of the scene costs every checked sample a query.
    height_step: float = 0.01
    stack_merge_tolerance: float = 0.01
    # The stack grown by this many cells on every side and raised by stack_margin (m): a
    # camera's heightmap reads a box's edge cells low (the steep pixels of its sides are
    # dropped) and its top to within about a centimetre, and the arm follows its plan to about
    # 0.01 rad (a centimetre at the forearm's end).
    stack_dilation: int = 3
    stack_margin: float = 0.02
    # Largest joint move (rad, any joint) between two checked samples of a trajectory: at the
    # arm's reach (1.3 m) 0.02 rad moves a point at most 2.6 cm, less than a link's or a
    # wall's thickness.
    max_joint_step: float = 0.02

    def __post_init__(self) -> None:
        for name in ('clearance', 'tool_radius', 'place_slack', 'height_step',
                     'max_joint_step', 'stack_dilation', 'stack_margin'):
            if not getattr(self, name) >= 0 or not math.isfinite(getattr(self, name)):
                raise ValueError(f'{name} must be a finite number >= 0, got '
                                 f'{getattr(self, name)}')


@dataclass(frozen=True)
class Collision:
    """The first pair found closer than the clearance."""

    body: str          # an arm link name, 'suction tool' or 'held parcel'
    obstacle: str      # e.g. 'container_0 wall y- (arm side)', 'container_1 stack at ...'
    distance: float    # m (negative: penetration)
    sample: int        # index into the checked trajectory
    point: tuple[float, float, float]   # on the obstacle, base frame (m)

    def describe(self) -> str:
        return (f'{self.body} {"touches" if self.distance <= 0 else "comes within"} the '
                f'{self.obstacle} ({self.distance * 100:.1f} cm at '
                f'({self.point[0]:.2f}, {self.point[1]:.2f}, {self.point[2]:.2f}) m in base)')


def stack_boxes(heightmap_m: np.ndarray, cell: float, step: float = 0.01,
                tolerance: float = 0.0) -> list[tuple[int, int, int, int, float]]:
    """The heightmap as boxes (x0, y0, x1, y1 cells, exclusive ends; top m) whose union covers
    every cell at least as high as it is (rounded up to `step`), and no cell more than
    `tolerance` higher. Greedy, tallest first: a box grows from the highest cell not yet
    covered over the cells within `tolerance` below its top, and over cells already covered
    by a taller box (the boxes may overlap: their union is the obstacle). Zero-height cells
    give no box. A camera's map of a few flat tops, read a few millimetres apart from cell
    to cell, so becomes about one box per top instead of one per run of equal cells."""
    h = np.asarray(heightmap_m, dtype=float)
    if h.ndim != 2 or h.size == 0:
        return []
    scale = step if step > 0 else 1.0
    q = np.ceil(np.maximum(h, 0.0) / step - 1e-6) if step > 0 else h.copy()
    slack = tolerance / scale + 1e-9
    n_x, n_y = q.shape
    remaining = np.where(q > 0, q, -1.0)
    boxes: list[tuple[int, int, int, int, float]] = []
    level, acc = None, None
    while True:
        flat = int(np.argmax(remaining))
        top = float(remaining.flat[flat])
        if top <= 0:
            break
        i, j = divmod(flat, n_y)
        if top != level:
            # Tallest first: every cell higher than `top` is covered already, so a box at
            # `top` may take any cell from `top - tolerance` up. Sums of those over any
            # rectangle in O(1): it grows by a row or a column when all of it is allowed.
            level = top
            acc = np.zeros((n_x + 1, n_y + 1), dtype=np.int32)
            acc[1:, 1:] = ((q >= top - slack) & (q > 0)).cumsum(axis=0).cumsum(axis=1)

        def full(x0: int, y0: int, x1: int, y1: int) -> bool:
            return int(acc[x1, y1] - acc[x0, y1] - acc[x1, y0] + acc[x0, y0]) == \
                (x1 - x0) * (y1 - y0)

        def reach(lo: int, hi: int, ok) -> int:
            """The farthest e in [lo, hi] with ok(e) (ok(lo) holds, ok is monotone)."""
            while lo < hi:
                mid = (lo + hi + 1) // 2
                lo, hi = (mid, hi) if ok(mid) else (lo, mid - 1)
            return lo

        # Each side as far as it goes at once (a binary search), until none moves.
        x0, y0, x1, y1 = i, j, i + 1, j + 1
        while True:
            box = (x0, y0, x1, y1)
            x0 = reach(-x0, 0, lambda e: full(-e, y0, x1, y1)) * -1
            x1 = reach(x1, n_x, lambda e: full(x0, y0, e, y1))
            y0 = reach(-y0, 0, lambda e: full(x0, -e, x1, y1)) * -1
            y1 = reach(y1, n_y, lambda e: full(x0, y0, x1, e))
            if (x0, y0, x1, y1) == box:
                break
        remaining[x0:x1, y0:y1] = -1.0
        boxes.append((x0, y0, x1, y1, top * scale))
    return boxes


def dilate(heightmap: np.ndarray, cells: int) -> np.ndarray:
    """Each cell the highest of the (2 cells + 1)^2 around it (vectorised, edges clamped)."""
    h = np.asarray(heightmap, dtype=float)
    if cells <= 0 or h.ndim != 2 or h.size == 0:
        return h
    out = h.copy()
    p = np.pad(h, cells, mode='edge')
    n, m = h.shape
    for dx in range(2 * cells + 1):
        for dy in range(2 * cells + 1):
            np.maximum(out, p[dx:dx + n, dy:dy + m], out=out)
    return out


def heightmap_from_image(data: bytes, height: int, width: int, step: int,
                         bigendian: bool = False, encoding: str = '32FC1') -> np.ndarray:
    """A heightmap (rows = x cells, columns = y cells, m) from a sensor_msgs/Image's fields
    (`32FC1`, as the agent publishes /agent/heightmap/observed)."""
    if encoding != '32FC1':
        raise ValueError(f'heightmap image encoding {encoding!r} is not 32FC1')
    dtype = np.dtype(np.float32).newbyteorder('>' if bigendian else '<')
    raw = np.frombuffer(data, dtype=np.uint8, count=step * height)
    rows = raw.reshape(height, step)[:, :width * 4]
    return np.ascontiguousarray(rows).view(dtype).reshape(height, width).astype(float)


class PlanningScene:
    """A PyBullet planning client with the UR10, the tool, the held parcel and the cell."""

    def __init__(self, layout: CellLayout | None = None, robot: str = 'ur10',
                 config: CollisionConfig | None = None) -> None:
        from bpp_arm.urdf import ur10_urdf_path

        self.layout = layout or CellLayout()
        self.robot = robot
        self.config = config or CollisionConfig()
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        # base_link is base turned by pi: base coincides with the client's origin.
        self.arm = pb.loadURDF(ur10_urdf_path(robot), [0, 0, 0],
                               pb.getQuaternionFromEuler([0, 0, math.pi]), useFixedBase=True,
                               physicsClientId=c)
        joints, links = {}, {}
        for j in range(pb.getNumJoints(self.arm, physicsClientId=c)):
            info = pb.getJointInfo(self.arm, j, physicsClientId=c)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        self.joints = [joints[n] for n in JOINT_NAMES]
        self.link_names = {i: n for n, i in links.items()}
        self.link_names[-1] = 'base_link'
        self._checked_links = {links[n] for n in MOVING_LINKS}
        # Links the held parcel may hit (wrist 3 holds it, 0.1 m of tool between them).
        self._self_links = {links[n] for n in MOVING_LINKS if n != 'wrist_3_link'}
        tcp = self.layout.tcp_offset
        shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=self.config.tool_radius,
                                        height=max(tcp, 1e-3), physicsClientId=c)
        self.tool = pb.createMultiBody(0.0, shape, physicsClientId=c)
        self._link_spheres(links)
        self._parcels: dict[tuple[float, float, float], int] = {}
        self.obstacles: dict[int, str] = {}
        self._stack_bodies: dict[int, list[int]] = {}   # container -> its stack's bodies
        self._stack_boxes: dict[int, list] = {}
        self._stack_cell: dict[int, float] = {}
        self._build_static()

    def _link_spheres(self, links: dict[str, int]) -> None:
        """Spheres rigid with the DH frame of each link the held parcel may touch that together
        hold the link's
        collision AABB (taken with the arm stretched out, where the links lie along the axes;
        a long link is cut into near-cubic pieces along its length): the cheap bound check()
        uses to skip the held parcel's query against the arm where it cannot touch."""
        c = self.client
        self.set_joints(np.zeros(6))
        frames = link_frames(np.zeros(6), self.robot)
        centres, radii, owner = [], [], []
        for b, name in enumerate(MOVING_LINKS):
            if links[name] not in self._self_links:
                continue   # wrist 3 holds the parcel
            aabb = pb.getAABB(self.arm, links[name], physicsClientId=c)
            lo, hi = np.asarray(aabb[0]), np.asarray(aabb[1])
            extent = hi - lo
            axis = int(np.argmax(extent))
            pieces = max(1, math.ceil(extent[axis] / max(np.delete(extent, axis).max(), 0.05)))
            step = np.zeros(3)
            step[axis] = extent[axis] / pieces
            piece = extent.copy()
            piece[axis] = step[axis]
            inverse = np.linalg.inv(frames[b])
            for i in range(pieces):
                mid = lo + piece / 2 + i * step
                centres.append((inverse @ np.append(mid, 1.0))[:3])
                radii.append(float(np.linalg.norm(piece)) / 2)
                owner.append(b)
        # The spheres of the links the held parcel may touch: their frame, centre in it,
        # radius.
        self._own_links = np.array(owner)
        self._own_centres = np.array(centres)
        self._own_radii = np.array(radii)

    def parcel_centres(self, poses: np.ndarray, height: float,
                       grasp_offset: tuple[float, float]) -> np.ndarray:
        """The held parcel's centre (n, 3) for tool0 poses (n, 4, 4), hanging `height` (m)
        under the cup, held `grasp_offset` off its top-face centre. The parcel's frame is
        tool0's with y turned over (tool0 points down): its centre lies -ox along tool0 x and
        +oy along tool0 y from the cup."""
        return poses[:, :3, 3] + poses[:, :3, 2] * (self.layout.tcp_offset + height / 2) \
            - grasp_offset[0] * poses[:, :3, 0] + grasp_offset[1] * poses[:, :3, 1]

    def _may_touch_own_links(self, frames: np.ndarray, centres: np.ndarray,
                             half: np.ndarray) -> np.ndarray:
        """Per sample (frames (n, 6, 4, 4) from link_frames; the held parcel's box: centres
        (n, 3), half sizes (3,), tool0's orientation): False where the parcel's box clears
        the spheres of every link it may touch, so its query against them would come back
        empty."""
        link = frames[:, self._own_links]
        links = (link[..., :3, :3] @ self._own_centres[..., None])[..., 0] + link[..., :3, 3]
        local = (links - centres[:, None]) @ frames[:, 5, :3, :3]
        gap = np.maximum(np.abs(local) - half, 0.0)
        return (np.sqrt((gap ** 2).sum(axis=-1)) - self._own_radii <= 1e-6).any(axis=1)

    # -- the scene ---------------------------------------------------------------------------

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __enter__(self) -> 'PlanningScene':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _compound_bodies(self, name: str, kinds: list, halves: list, radii: list,
                         lengths: list, centres: list, orientations: list,
                         base: np.ndarray | None = None) -> list[int]:
        """One static body of these shapes (frames relative to `base`), an obstacle called
        `name`. PyBullet keeps at most MAX_COMPOUND_SHAPES shapes of one compound, so each
        further group of them is a fixed link of the body: one query per checked sample covers
        them all."""
        c = self.client
        if base is None:
            base = np.eye(4)
        quat = _quat_from_matrix(base[:3, :3])
        shapes = []
        for i in range(0, len(kinds), MAX_COMPOUND_SHAPES):
            part = slice(i, i + MAX_COMPOUND_SHAPES)
            shapes.append(pb.createCollisionShapeArray(
                kinds[part], radii=radii[part], halfExtents=halves[part],
                lengths=lengths[part], collisionFramePositions=centres[part],
                collisionFrameOrientations=orientations[part], physicsClientId=c))
        links = len(shapes) - 1
        origin, identity = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]
        body = pb.createMultiBody(
            0.0, shapes[0], basePosition=base[:3, 3].tolist(), baseOrientation=quat,
            linkMasses=[0.0] * links, linkCollisionShapeIndices=shapes[1:],
            linkVisualShapeIndices=[-1] * links, linkPositions=[origin] * links,
            linkOrientations=[identity] * links, linkInertialFramePositions=[origin] * links,
            linkInertialFrameOrientations=[identity] * links, linkParentIndices=[0] * links,
            linkJointTypes=[pb.JOINT_FIXED] * links, linkJointAxis=[[0.0, 0.0, 1.0]] * links,
            physicsClientId=c)
        self.obstacles[body] = name
        return [body]

    def _remove_bodies(self, bodies: list[int]) -> None:
        for body in bodies:
            pb.removeBody(body, physicsClientId=self.client)
            del self.obstacles[body]

    def _build_static(self) -> None:
        """One static body of the cell (every container's floor and walls, the conveyor, the
        pedestal, the floor), in base; a contact is named by the part nearest its point."""
        lay = self.layout
        L, W, H = lay.container_size
        t = lay.wall_thickness
        walls = {
            'floor': ((L / 2 + t, W / 2 + t, t / 2), (L / 2, W / 2, -t / 2)),
            'wall x-': ((t / 2, W / 2 + t, H / 2), (-t / 2, W / 2, H / 2)),
            'wall x+': ((t / 2, W / 2 + t, H / 2), (L + t / 2, W / 2, H / 2)),
            'wall y-': ((L / 2, t / 2, H / 2), (L / 2, -t / 2, H / 2)),
            'wall y+': ((L / 2, t / 2, H / 2), (L / 2, W + t / 2, H / 2)),
        }
        # (name, centre in base, rotation, half extents; a cylinder: radius, half height).
        self._parts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, bool]] = []
        self._arm_side: set[str] = set()
        for k in range(lay.n_containers):
            base = lay.base_from_container(k)
            rot = base[:3, :3]
            parts = [(f'container_{k} {name}', rot @ np.asarray(centre) + base[:3, 3], rot,
                      np.asarray(half, float), False)
                     for name, (half, centre) in walls.items()]
            # The wall nearest the robot's base axis.
            near = min((p for p in parts if 'wall' in p[0]),
                       key=lambda p: np.linalg.norm(p[1][:2]))
            self._arm_side.add(near[0])
            self._parts.extend(parts)
        cx, cy, cz, hx, hy, hz = lay.conveyor_box
        self._parts.append(('conveyor', np.array([cx, cy, cz]), np.eye(3),
                            np.array([hx, hy, hz]), False))
        self._parts.append(('floor', np.array([0.0, 0.0, lay.floor_z - 0.01]), np.eye(3),
                            np.array([5.0, 5.0, 0.01]), False))
        px, py, radius, top = lay.pedestal
        height = top - lay.floor_z
        self._parts.append(('pedestal', np.array([px, py, lay.floor_z + height / 2]), np.eye(3),
                            np.array([radius, height / 2]), True))
        self._cell_bodies = set(self._compound_bodies(
            'cell', [pb.GEOM_CYLINDER if cyl else pb.GEOM_BOX for *_, cyl in self._parts],
            [h.tolist() if not cyl else [0.0, 0.0, 0.0] for *_, h, cyl in self._parts],
            [float(h[0]) if cyl else 0.0 for *_, h, cyl in self._parts],
            [2.0 * float(h[1]) if cyl else 0.0 for *_, h, cyl in self._parts],
            [p[1].tolist() for p in self._parts],
            [_quat_from_matrix(p[2]) for p in self._parts]))

    def _part_name(self, point: np.ndarray) -> str:
        """The part of the cell body nearest a point (base frame)."""
        best, name = np.inf, 'cell'
        for part, centre, rot, half, cyl in self._parts:
            local = rot.T @ (np.asarray(point) - centre)
            if cyl:
                d = np.hypot(max(np.hypot(local[0], local[1]) - half[0], 0.0),
                             max(abs(local[2]) - half[1], 0.0))
            else:
                d = float(np.linalg.norm(np.maximum(np.abs(local) - half, 0.0)))
            if d < best:
                best, name = d, part
        return name

    def set_stack(self, heightmap_m: np.ndarray | None, cell: float | None = None,
                  container: int = 0) -> int:
        """The parcels in container `container`, from its heightmap (metres above its floor
        per cell, container frame; cell: the cell size in m, default the container's length
        over the heightmap's rows). None: that container is empty. Returns the number of
        boxes the stack became."""
        k = self.layout._index(container)
        self._remove_bodies(self._stack_bodies.pop(k, []))
        self._stack_boxes[k] = []
        if heightmap_m is None or np.size(heightmap_m) == 0:
            return 0
        h = np.asarray(heightmap_m, dtype=float)
        if cell is None:
            cell = self.layout.container_size[0] / h.shape[0]
        # A top-down camera reads the walls' top edges into the outermost cells: they are the
        # walls, already in the scene (a parcel against a wall still reaches it by the
        # dilation from its inner cells).
        h = h.copy()
        h[:1, :] = h[-1:, :] = 0.0
        h[:, :1] = h[:, -1:] = 0.0
        grown = dilate(h, self.config.stack_dilation)
        # Raised where there is a parcel (not the floor's few millimetres of depth noise).
        grown = np.where(grown > NOISE_FLOOR, grown + self.config.stack_margin, 0.0)
        boxes = stack_boxes(grown, cell, self.config.height_step,
                            self.config.stack_merge_tolerance)
        if not boxes:
            return 0
        b = np.asarray(boxes, dtype=float)
        halves = np.stack([(b[:, 2] - b[:, 0]) * cell / 2, (b[:, 3] - b[:, 1]) * cell / 2,
                           b[:, 4] / 2], axis=1)
        centres = np.stack([(b[:, 2] + b[:, 0]) * cell / 2, (b[:, 3] + b[:, 1]) * cell / 2,
                            b[:, 4] / 2], axis=1)
        self._stack_boxes[k] = boxes
        self._stack_cell[k] = cell
        n = len(boxes)
        self._stack_bodies[k] = self._compound_bodies(
            f'container_{k} stack', [pb.GEOM_BOX] * n, halves.tolist(), [0.0] * n, [0.0] * n,
            centres.tolist(), [[0.0, 0.0, 0.0, 1.0]] * n, self.layout.base_from_container(k))
        return len(boxes)

    def set_stacks(self, heightmaps, cell: float | None = None) -> int:
        """Every container's stack at once (heightmaps[k] or None); the number of boxes."""
        n = 0
        for k in range(self.layout.n_containers):
            hm = heightmaps[k] if heightmaps is not None and k < len(heightmaps) else None
            n += self.set_stack(hm, cell, k)
        return n

    def _parcel(self, size: tuple[float, float, float]) -> int:
        key = tuple(round(float(s), 4) for s in size)
        body = self._parcels.get(key)
        if body is None:
            shape = pb.createCollisionShape(pb.GEOM_BOX,
                                            halfExtents=[max(s / 2, 1e-3) for s in key],
                                            physicsClientId=self.client)
            body = pb.createMultiBody(0.0, shape, basePosition=[0, 0, -50],
                                      physicsClientId=self.client)
            self._parcels[key] = body
        return body

    def _name(self, body: int, point: np.ndarray) -> str:
        name = self.obstacles.get(body, f'body {body}')
        if body in self._cell_bodies:
            name = self._part_name(point)
        for k, stack in self._stack_bodies.items():
            if body not in stack:
                continue
            p = np.linalg.inv(self.layout.base_from_container(k)) @ np.append(point, 1.0)
            x, y = (p[:2] / self._stack_cell[k]).astype(int)
            for x0, y0, x1, y1, top in self._stack_boxes[k]:
                if x0 - 1 <= x <= x1 and y0 - 1 <= y <= y1 and abs(p[2] - top) < 0.5:
                    return (f'container_{k} stack at cells x {x0}-{x1 - 1}, y {y0}-{y1 - 1} '
                            f'(top {top:.2f} m)')
        if name in self._arm_side:
            return name + ' (arm side)'
        return name

    def top_z(self) -> float:
        """The highest point of every container's walls and stack as the scene holds it
        (base z, m)."""
        lay = self.layout
        z = max(lay.wall_top_z(k) for k in range(lay.n_containers))
        for k, boxes in self._stack_boxes.items():
            if boxes:
                z = max(z, lay.container_poses[k][2] + max(b[4] for b in boxes))
        return float(z)

    # -- queries -----------------------------------------------------------------------------

    def set_joints(self, q: np.ndarray) -> None:
        pb.resetJointStatesMultiDof(self.arm, self.joints, [[float(v)] for v in q],
                                    physicsClientId=self.client)

    def check(self, positions: np.ndarray, parcel: tuple[float, float, float] | None = None,
              parcel_mode: np.ndarray | None = None, every: bool = False,
              grasp_offset: tuple[float, float] = (0.0, 0.0)) -> Collision | None:
        """The first collision along joint positions (N, 6), or None when every checked sample
        clears. parcel: the held parcel's size (m, along tool0 x, y and hanging down z);
        grasp_offset: where the cup holds it, from its top-face centre in its own frame (m,
        planning.plan_pick_and_place's);
        parcel_mode (N,): per sample 0 = not held, 1 = held, checked with the clearance,
        2 = held and being lifted off or set down (place_slack smaller, no clearance); default
        all 1. Samples within max_joint_step (every joint) of the last checked one are skipped,
        but never the first or the last, nor a change of mode; every: check every sample."""
        cfg = self.config
        q = np.asarray(positions, dtype=float).reshape(-1, 6)
        n = len(q)
        if n == 0:
            return None
        mode = np.ones(n, dtype=np.int8) if parcel_mode is None else \
            np.asarray(parcel_mode, dtype=np.int8)
        if parcel is None:
            mode = np.zeros(n, dtype=np.int8)
        picked = _subsample(q, 0.0 if every else cfg.max_joint_step, mode)
        frames = link_frames(q[picked], self.robot)
        poses = frames[:, 5]
        # Everything placed at each checked sample, computed for all of them at once.
        tcp = self.layout.tcp_offset
        quats = _quats_from_matrices(poses[:, :3, :3]).tolist()
        tools = (poses[:, :3, 3] + poses[:, :3, 2] * (tcp / 2)).tolist()
        joints = [[[v] for v in row] for row in q[picked].tolist()]
        modes = mode[picked].tolist()
        held = {}
        if parcel is not None:
            held[1] = self._parcel(parcel)
            held[2] = self._parcel(tuple(max(s - 2 * cfg.place_slack, 1e-3) for s in parcel))
            centres = self.parcel_centres(poses, parcel[2], grasp_offset)
            # Where the parcel's box may touch the arm's own links (spheres around them):
            # elsewhere that query would come back empty.
            own = self._may_touch_own_links(frames, centres, np.asarray(parcel) / 2).tolist()
            centres = centres.tolist()
        obstacles = list(self.obstacles)
        stacks = {b for bodies in self._stack_bodies.values() for b in bodies}
        checked, names = self._checked_links, self.link_names
        c = self.client
        hit = None
        for k, i in enumerate(picked.tolist()):
            pb.resetJointStatesMultiDof(self.arm, self.joints, joints[k], physicsClientId=c)
            pb.resetBasePositionAndOrientation(self.tool, tools[k], quats[k],
                                               physicsClientId=c)
            bodies = [(self.arm, None, cfg.clearance), (self.tool, TOOL, cfg.clearance)]
            m = modes[k]
            if m:
                pb.resetBasePositionAndOrientation(held[m], centres[k], quats[k],
                                                   physicsClientId=c)
                bodies.append((held[m], PARCEL, cfg.clearance if m == 1 else 0.0))
            for body, label, need in bodies:
                for obstacle in obstacles:
                    if m == 2 and body == held[2] and obstacle in stacks:
                        continue   # set down beside its neighbours: the packing rules' call
                    for pt in pb.getClosestPoints(body, obstacle, need, physicsClientId=c):
                        if label is None and pt[3] not in checked:
                            continue
                        if pt[8] < need and (hit is None or pt[8] < hit[1][8]):
                            hit = (names[pt[3]] if label is None else label, pt)
                if hit is not None:
                    break
            if hit is None and m and own[k]:
                # The held parcel against the arm's own links (a wrist swung down beside a
                # wide parcel): touching, no clearance (the cup holds it against wrist 3).
                for pt in pb.getClosestPoints(held[m], self.arm, 0.0, physicsClientId=c):
                    if pt[4] in self._self_links and pt[8] < 0.0 and \
                            (hit is None or pt[8] < hit[1][8]):
                        hit = (PARCEL, pt)
            if hit is not None:
                hit = self._collision(hit[0], hit[1], i)
                break
        for body in held.values():   # out of the way of every other query
            pb.resetBasePositionAndOrientation(body, [0, 0, -50], [0, 0, 0, 1],
                                               physicsClientId=c)
        return hit

    def _collision(self, label: str, pt, sample: int) -> Collision:
        point = np.asarray(pt[6], dtype=float)
        obstacle = f"arm's {self.link_names.get(pt[4], pt[4])}" if pt[2] == self.arm else \
            self._name(pt[2], point)
        return Collision(body=label, obstacle=obstacle, distance=float(pt[8]),
                         sample=int(sample), point=tuple(float(v) for v in point))


def _subsample(q: np.ndarray, step: float, mode: np.ndarray) -> np.ndarray:
    """Indices of the samples to check: the first, the last, each where the parcel mode
    changes, and one each time the path (the largest joint move, summed over samples) has
    gone another `step` rad: no joint moves more than `step` between two checked samples."""
    n = len(q)
    if step <= 0 or n <= 2:
        return np.arange(n)
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(q, axis=0)).max(axis=1))])
    bucket = np.floor(travel / step)
    keep = np.zeros(n, dtype=bool)
    keep[[0, n - 1]] = True
    # The sample before the path passes a whole step (so the move between kept samples
    # stays within it) and every change of mode.
    keep[:-1] |= bucket[1:] != bucket[:-1]
    keep[1:] |= mode[1:] != mode[:-1]
    return np.flatnonzero(keep)


def _quat_from_matrix(r: np.ndarray) -> list[float]:
    """Quaternion (x, y, z, w) of a rotation matrix."""
    return _quats_from_matrices(np.asarray(r, dtype=float)[None])[0].tolist()


def _quats_from_matrices(m: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotation matrices (n, 3, 3) -> (n, 4): per matrix from its
    largest of the trace and the diagonal, the well-conditioned one of the four formulas."""
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    tr = d0 + d1 + d2
    case = np.where(tr > 0, 0, np.where((d0 > d1) & (d0 > d2), 1, np.where(d1 > d2, 2, 3)))
    big = np.choose(case, [tr + 1.0, 1.0 + d0 - d1 - d2, 1.0 + d1 - d0 - d2,
                           1.0 + d2 - d0 - d1])
    s = np.sqrt(np.maximum(big, 1e-300)) * 2
    a = m[:, 2, 1] - m[:, 1, 2]   # 4 w x
    b = m[:, 0, 2] - m[:, 2, 0]   # 4 w y
    c = m[:, 1, 0] - m[:, 0, 1]   # 4 w z
    e = m[:, 0, 1] + m[:, 1, 0]   # 4 x y
    f = m[:, 0, 2] + m[:, 2, 0]   # 4 x z
    g = m[:, 1, 2] + m[:, 2, 1]   # 4 y z
    q = np.empty((len(m), 4))
    q[:, 0] = np.choose(case, [a, s * s / 4, e, f]) / s
    q[:, 1] = np.choose(case, [b, e, s * s / 4, g]) / s
    q[:, 2] = np.choose(case, [c, f, g, s * s / 4]) / s
    q[:, 3] = np.choose(case, [s * s / 4, a, b, c]) / s
    return q
