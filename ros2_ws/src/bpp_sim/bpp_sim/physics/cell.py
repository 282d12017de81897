"""The packing cell: containers with their depth cameras, parcels, settling, and (optionally)
the UR10 with its suction tool and the conveyor.

`Cell` is the world's API for both users: the Gymnasium `PhysicsPacking` (direct mode) and the
ROS cell node (arm mode). It knows nothing about grids, policies or ROS.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pybullet as pb

from bpp_arm.layout import container_frames_world
from bpp_sim.physics.camera import CameraParams, DepthCamera, fit_fov_deg
from bpp_sim.physics.containers import ContainerGeometry, spawn_container
from bpp_sim.physics.conveyor import ConveyorParams
from bpp_sim.physics.heightmap import ObservedHeightmap, heightmap_from_depth
from bpp_sim.physics.parcels import ParcelSpec, spawn_parcel
from bpp_sim.physics.placement import PlacementErrorModel
from bpp_sim.physics.settling import (FALLEN, OutcomeParams, SettleParams, SettleReport,
                                      classify, settle)
from bpp_sim.physics.transforms import (quat_from_matrix, quat_from_yaw, rotation_matrices,
                                        world_extents)
from bpp_sim.physics.world import PhysicsParams, World


# Sideways slide (m) of a release off a neighbour it overlaps: a compliant descent slides
# along its side by placement error plus a margin (the physics env plans with the same reach).
RELEASE_SLACK = 0.04
# Simulated s between the joint states a tracked plan is checked on (Cell.follow): the cell
# node's joint_state_rate default, 100 Hz, at which the arm node checks them.
JOINT_STATE_PERIOD = 0.01


@dataclass(frozen=True)
class CellConfig:
    """Everything that shapes the cell. Where its containers stand is bpp_arm.layout's cell
    (`container_frames_world`), the definition the arm's planner takes its container poses
    from: container 0 beside the arm on +y, container 1 its mirror on -y, a third (small ones
    only) behind the arm; each frame's origin in the corner far from the arm."""

    n_containers: int = 1
    # Size and look of every container (its `origin` and `yaw` are ignored: the layout places
    # each).
    container: ContainerGeometry = field(default_factory=ContainerGeometry)
    camera: CameraParams = field(default_factory=CameraParams)
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    settle: SettleParams = field(default_factory=SettleParams)
    outcome: OutcomeParams = field(default_factory=OutcomeParams)
    placement_error: PlacementErrorModel = field(default_factory=PlacementErrorModel)
    # Arm mode: the UR10 on its pedestal and the conveyor (not needed for direct mode).
    with_arm: bool = False
    conveyor: ConveyorParams = field(default_factory=ConveyorParams)
    # False: the arm's links collide with nothing (a planner without an arm collision model
    # decides where boxes go); the held parcel always collides.
    arm_collisions: bool = True
    # How far (m) the box top may be from the suction cup face for the cup to grip it.
    suction_reach: float = 0.02
    # Draw the floor (for pictures; it slows the depth camera's TinyRenderer down).
    floor_visual: bool = False

    def __post_init__(self) -> None:
        if self.n_containers < 1:
            raise ValueError(f'n_containers must be >= 1, got {self.n_containers}')
        if not self.suction_reach > 0:
            raise ValueError(f'suction_reach must be > 0 m, got {self.suction_reach}')
        self.container_frames()   # too many containers, out of reach: say so now

    def container_frames(self) -> tuple[tuple[float, float, float, float], ...]:
        """World pose (x, y, z, yaw) of every container's frame (bpp_arm.layout's cell)."""
        g = self.container
        return container_frames_world(self.n_containers, (g.length, g.width, g.height),
                                      g.wall_thickness)

    def container_origins(self) -> tuple[tuple[float, float, float], ...]:
        """World position of every container frame's origin."""
        return tuple(f[:3] for f in self.container_frames())

    def container_geometry(self, index: int) -> ContainerGeometry:
        x, y, z, yaw = self.container_frames()[index]
        return replace(self.container, origin=(x, y, z), yaw=yaw)


# An arm link and an obstacle closer than this (m; negative: penetrating) touch.
CONTACT_DISTANCE = 0.0


@dataclass
class ParcelRecord:
    """One parcel in the cell: its spec, body and what was planned for it (container frame)."""

    spec: ParcelSpec
    body: int
    container: int
    planned_centre: np.ndarray
    planned_quat: np.ndarray
    released_centre: np.ndarray
    released_quat: np.ndarray
    # The planned slide (m, x and y) from planned_centre toward a wall or neighbour: the
    # release's lean (PlacementErrorModel.bias), which the face it meets may stop short.
    lean: np.ndarray = field(default_factory=lambda: np.zeros(2))


class Cell:
    def __init__(self, config: CellConfig | None = None, gui: bool = False) -> None:
        self.config = config or CellConfig()
        self.world = World(self.config.physics, gui=gui, floor_visual=self.config.floor_visual)
        self.containers = [self.config.container_geometry(i)
                           for i in range(self.config.n_containers)]
        g0 = self.containers[0]
        fov = self.config.camera.fov_deg or fit_fov_deg(self.config.camera, g0.length,
                                                        g0.width, g0.height)
        self.cameras = [DepthCamera(self.config.camera, g.centre_world, fov, yaw=g.yaw)
                        for g in self.containers]
        self.parcels: dict[str, ParcelRecord] = {}
        self.on_conveyor: dict[str, tuple[ParcelSpec, int]] = {}
        self.arm = None
        self.conveyor = None
        self._view_bodies: dict[int, int] = {}   # container -> its camera's view (arm_in_view)
        self._build()

    # -- world -------------------------------------------------------------------------------

    def _build(self) -> None:
        self.container_bodies = [spawn_container(self.world, g) for g in self.containers]
        if self.config.with_arm:
            from bpp_sim.physics.robot import ready_q, UR10Arm
            from bpp_sim.physics.conveyor import Conveyor
            self.arm = UR10Arm(self.world, collisions=self.config.arm_collisions,
                               ready=ready_q(self.containers[0].height))
            self.conveyor = Conveyor(self.world, self.config.conveyor)
            # The cameras' view bodies now, not at the first arm_in_view: a body added to the
            # world changes its broadphase, and so the next steps' numbers, so it must come at
            # the same step in every run.
            for k in range(len(self.containers)):
                self._view_body(k)

    def reset(self) -> None:
        """Empty the cell: every parcel removed, the arm at home."""
        self.world.reset()
        self._view_bodies.clear()
        self.parcels.clear()
        self.on_conveyor.clear()
        self._build()

    def close(self) -> None:
        self.world.close()

    def step(self, dt: float) -> None:
        """Advance the simulation (and the belt, in arm mode) by dt seconds, in whole steps."""
        n = max(1, int(round(dt / self.world.params.time_step)))
        if self.conveyor is None:
            self.world.step(n)
            return
        for _ in range(n):
            self._advance_conveyor(self.world.params.time_step)
            self.world.step(1)

    # -- parcels -----------------------------------------------------------------------------

    def _check_new(self, spec: ParcelSpec, container: int) -> None:
        if spec.id in self.parcels:
            raise ValueError(f'parcel id {spec.id!r} is already in the cell')
        if not 0 <= container < len(self.containers):
            raise ValueError(f'container {container} does not exist '
                             f'(the cell has {len(self.containers)})')

    def place_direct(self, spec: ParcelSpec, container: int, centre: np.ndarray,
                     orientation: float | np.ndarray, rng: np.random.Generator,
                     error: PlacementErrorModel | None = None) -> ParcelRecord:
        """Release a parcel near its planned resting pose with the placement error model; it is
        not settled yet (call `settle()`).

        centre: planned box centre in the container frame (m); orientation: a yaw (rad) or a
        3x3 rotation (box axes -> container axes), as planned.
        """
        self._check_new(spec, container)
        error = error or self.config.placement_error
        centre = np.asarray(centre, dtype=float)
        planned = np.asarray(orientation, dtype=float)
        if planned.ndim == 0:
            planned = rotation_matrices(quat_from_yaw(float(planned)))[0]
        offset, dyaw = error.sample(rng)
        quat = quat_from_matrix(rotation_matrices(quat_from_yaw(dyaw))[0] @ planned)
        release = self._clear_release(spec, container, centre + offset, quat)
        geom = self.containers[container]
        body = spawn_parcel(self.world, spec, geom.to_world(release), geom.quat_to_world(quat))
        rec = ParcelRecord(spec, body, container, centre.copy(), quat_from_matrix(planned),
                           release, quat, np.array(error.bias, dtype=float))
        self.parcels[spec.id] = rec
        return rec

    def _clear_release(self, spec: ParcelSpec, container: int, centre: np.ndarray,
                       quat: np.ndarray, clearance: float = 0.0,
                       lateral_slack: float = RELEASE_SLACK) -> np.ndarray:
        """Where a robot would actually let go near `centre`, spawning inside nothing (the solver
        would blow an overlap apart): the footprint kept inside the walls (a cell guards its
        moves against them); a box overlapped by at most `lateral_slack` (and half the new box)
        sideways is slid off (a compliant descent slides along its side: placement error plus a
        neighbour's own displacement reach a couple of centimetres), one overlapped more is
        landed on (a lowered box stops on what is in the way)."""
        geom = self.containers[container]
        half = world_extents(np.asarray(spec.size), quat)[0] / 2
        inner = np.array([geom.length, geom.width])
        lo_wall = np.minimum(half[:2] + clearance, inner / 2)
        hi_wall = np.maximum(inner - half[:2] - clearance, inner / 2)
        centre = centre.copy()
        centre[:2] = np.clip(centre[:2], lo_wall, hi_wall)
        others = [r for r in self.parcels.values() if r.container == container]
        if not others:
            return centre
        pos, quats = self.world.poses([r.body for r in others])
        other_half = world_extents(np.array([r.spec.size for r in others]),
                                   geom.quat_to_container(quats)) / 2
        other_c = geom.to_container(pos)
        other_lo, other_hi = other_c - other_half, other_c + other_half
        squeezed = np.zeros(len(others), dtype=bool)
        for _ in range(3 * len(others)):
            overlap = np.minimum(centre + half, other_hi) - np.maximum(centre - half, other_lo)
            hit = np.flatnonzero((overlap > 0).all(axis=1) & ~squeezed)
            if not len(hit):
                break
            j = hit[np.argmax(overlap[hit].min(axis=1))]
            axis = int(np.argmin(overlap[j, :2]))
            if overlap[j, axis] > min(lateral_slack, half[axis]):
                centre[2] = other_hi[j, 2] + half[2] + clearance  # land on it
                continue
            moved = centre.copy()
            away = 1.0 if centre[axis] >= other_c[j, axis] else -1.0
            moved[axis] += away * (overlap[j, axis] + clearance)
            moved[:2] = np.clip(moved[:2], lo_wall, hi_wall)
            if np.allclose(moved, centre):
                # Squeezed between a wall and this box: the few millimetres are left to the
                # solver, as a real box is pressed into the gap.
                squeezed[j] = True
            centre = moved
        return centre

    def remove_parcel(self, box_id: str) -> None:
        """Take a parcel out of the cell: from a container, the conveyor or the cup."""
        if box_id in self.on_conveyor:
            _, body = self.on_conveyor.pop(box_id)
            self.conveyor.take(body)
        else:
            body = self.parcels.pop(box_id).body
        if self.arm is not None and self.arm.held == body:
            self.arm.set_suction(False, [])
        self.world.remove(body)

    def push(self, box_id: str, velocity: tuple[float, float, float]) -> None:
        """Give a parcel a linear velocity (m/s, world frame): a slide after release."""
        pb.resetBaseVelocity(self._body(box_id), list(velocity), [0.0, 0.0, 0.0],
                             physicsClientId=self.world.client)

    def resting(self, ids: list[str]) -> np.ndarray:
        """Which of these parcels are at rest now (the settle velocity tolerances), (N,) bool:
        for a caller that steps the world itself instead of `settle()`."""
        if not ids:
            return np.zeros(0, dtype=bool)
        lin, ang = self.world.velocities([self.parcels[i].body for i in ids])
        params = self.config.settle
        return ((np.linalg.norm(lin, axis=1) < params.linear_tolerance)
                & (np.linalg.norm(ang, axis=1) < params.angular_tolerance))

    def settle(self, release_height: float | None = None) -> SettleReport:
        """Step until every parcel rests (or the settle timeout)."""
        params = self.config.settle
        h = self.config.placement_error.release_height if release_height is None \
            else release_height
        # A released box must get time to reach what it rests on before "at rest" counts.
        fall = float(np.sqrt(2 * max(h, 0.0) / self.world.params.gravity)) + 0.02
        if fall > params.min_time:
            params = replace(params, min_time=fall)
        return settle(self.world, [r.body for r in self.parcels.values()], params)

    def box_poses(self, ids: list[str] | None = None, conveyor: bool = False
                  ) -> tuple[list[str], np.ndarray, np.ndarray]:
        """(ids, world centres (N, 3), quaternions xyzw (N, 4)) of the parcels filed in the
        cell; with `conveyor`, those on the conveyor (or in the cup, not filed yet) too."""
        if ids is None:
            ids = list(self.parcels) + (list(self.on_conveyor) if conveyor else [])
        pos, quat = self.world.poses([self._body(i) for i in ids])
        return ids, pos, quat

    def _body(self, box_id: str) -> int:
        if box_id in self.parcels:
            return self.parcels[box_id].body
        return self.on_conveyor[box_id][1]

    def spec(self, box_id: str) -> ParcelSpec:
        """The spec of a parcel filed in the cell or on the conveyor."""
        if box_id in self.parcels:
            return self.parcels[box_id].spec
        return self.on_conveyor[box_id][0]

    def outcomes(self) -> dict[str, dict]:
        """What every parcel is now: status, displaced flag, tilt, displacement and poses.

        A parcel planned for container k counts as inside only when it rests inside container
        k; in any other container or on the floor it has fallen.
        """
        ids, pos, quat = self.box_poses()
        out: dict[str, dict] = {}
        for k, geom in enumerate(self.containers):
            sel = [n for n, i in enumerate(ids) if self.parcels[i].container == k]
            if not sel:
                continue
            centres = geom.to_container(pos[sel])
            quats = geom.quat_to_container(quat[sel])
            planned = np.array([self.parcels[ids[n]].planned_centre for n in sel])
            planned_q = np.array([self.parcels[ids[n]].planned_quat for n in sel])
            leans = np.array([self.parcels[ids[n]].lean for n in sel])
            status, displaced, tilt, disp = classify(geom, centres, quats, planned,
                                                     planned_q, self.config.outcome, leans)
            for m, n in enumerate(sel):
                out[ids[n]] = {'status': str(status[m]), 'displaced': bool(displaced[m]),
                               'tilt': float(tilt[m]), 'displacement': float(disp[m]),
                               'container': k, 'centre': centres[m], 'quat': quats[m]}
        return out

    def settled_extents(self, box_id: str, quat: np.ndarray) -> np.ndarray:
        """Axis-aligned extents (m) of a parcel at an orientation."""
        r = np.abs(rotation_matrices(quat)[0])
        return r @ np.asarray(self.parcels[box_id].spec.size)

    def inside_volume(self, container: int) -> float:
        """Volume (m^3) of the parcels planned for `container` that have not fallen."""
        outs = self.outcomes()
        return float(sum(np.prod(self.parcels[i].spec.size) for i, o in outs.items()
                         if o['container'] == container and o['status'] != FALLEN))

    # -- arm mode ----------------------------------------------------------------------------

    def _need_arm(self) -> None:
        if self.arm is None or self.conveyor is None:
            raise RuntimeError('arm mode needs a cell built with CellConfig(with_arm=True)')

    def spawn_at_pick(self, spec: ParcelSpec, ride: bool = False) -> int:
        """Put a parcel on the conveyor: at the pick station, or at the belt's start (ride)."""
        self._need_arm()
        if spec.id in self.parcels or spec.id in self.on_conveyor:
            raise ValueError(f'parcel id {spec.id!r} is already in the cell')
        body = self.conveyor.spawn(spec) if ride else self.conveyor.spawn_at_station(spec)
        self.on_conveyor[spec.id] = (spec, body)
        return body

    def feed_conveyor(self, specs: list[ParcelSpec]) -> None:
        """Parcels that arrive on the belt one per conveyor interval as the cell steps."""
        self._need_arm()
        for spec in specs:
            if spec.id in self.parcels or spec.id in self.on_conveyor or \
                    any(p.id == spec.id for p in self.conveyor.pending):
                raise ValueError(f'parcel id {spec.id!r} is already in the cell')
        self.conveyor.feed(list(specs))

    def _advance_conveyor(self, dt: float) -> None:
        for body in self.conveyor.advance(dt):
            spec = next(s for b, s in self.conveyor.queue if b == body)
            self.on_conveyor[spec.id] = (spec, body)

    def belt_moving(self) -> bool:
        """A parcel is on its way along the belt (fed, or riding and not at the station)."""
        self._need_arm()
        conveyor = self.conveyor
        if conveyor.pending:
            return True
        if not conveyor.queue:
            return False
        return conveyor.at_station() is None or len(conveyor.queue) > 1

    def arm_in_view(self, container: int) -> bool:
        """True when a link of the arm (its collision meshes) or the held parcel is inside the
        container camera's view of the container: the pyramid from the camera to the
        container's inner floor, where it would stand between the camera and the heightmap."""
        self._need_arm()
        view = self._view_body(container)
        bodies = [self.arm.body] + ([self.arm.held] if self.arm.held is not None else [])
        return any(pb.getClosestPoints(b, view, 0.0, physicsClientId=self.world.client)
                   for b in bodies)

    def _view_body(self, container: int) -> int:
        """The container camera's view pyramid as a body that collides with nothing."""
        c = self.world.client
        if container not in self._view_bodies:
            geom, apex = self.containers[container], np.asarray(
                self.cameras[container].position, dtype=float)
            corners = list(geom.to_world(np.array(
                [[0.0, 0.0, 0.0], [geom.length, 0.0, 0.0], [geom.length, geom.width, 0.0],
                 [0.0, geom.width, 0.0]])))
            # A convex hull of its vertices; it collides with nothing (mask 0) and is queried
            # with getClosestPoints only.
            shape = pb.createCollisionShape(
                pb.GEOM_MESH, vertices=[(v - apex).tolist() for v in corners] + [[0, 0, 0]],
                physicsClientId=c)
            body = pb.createMultiBody(0.0, shape, -1, basePosition=apex.tolist(),
                                      physicsClientId=c)
            pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
            self._view_bodies[container] = body
        return self._view_bodies[container]

    def joint_states(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        self._need_arm()
        return self.arm.joint_states()

    def set_joint_targets(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        self._need_arm()
        self.arm.set_joint_targets(q, qd)

    def set_suction(self, on: bool) -> str | None:
        """Suction on grasps the parcel under the cup (returns its id), off releases (returns
        the id let go); None when there is none."""
        self._need_arm()
        bodies = {b: i for i, (_, b) in self.on_conveyor.items()}
        bodies.update({r.body: i for i, r in self.parcels.items()})
        held = self.arm.set_suction(on, list(bodies), reach=self.config.suction_reach)
        if held is None:
            return None
        box_id = bodies[held]
        if on and box_id in self.on_conveyor:
            self.conveyor.take(held)
        return box_id

    def arm_contacts(self) -> set[tuple[str, str]]:
        """What the arm's links (and the suction tool, `suction_tool`) touch now among the
        containers' walls, the parcels filed in a container, the conveyor and the pedestal,
        as (link, obstacle) pairs; the held parcel, the parcels on the belt and the cup on
        the parcel it let go last are not counted (they touch the cup by design)."""
        self._need_arm()
        c = self.world.client
        names = {b: f'container_{k}' for k, b in enumerate(self.container_bodies)}
        held = self.arm.held
        names.update({r.body: f'parcel {i}' for i, r in self.parcels.items()
                      if r.body != held and r.container >= 0})
        names[self.conveyor.belt] = 'conveyor'
        names[self.arm.pedestal] = 'pedestal'
        out = set()
        for pt in pb.getContactPoints(bodyA=self.arm.body, physicsClientId=c):
            # The contact manifolds also hold points still apart (up to Bullet's contact
            # breaking threshold, about 2 cm): only touching or penetrating ones count. The
            # cup on the top of the parcel it just let go is the release, not a collision.
            if pt[3] == self.arm.tool and pt[2] == self.arm.released:
                continue
            if pt[2] in names and pt[8] <= CONTACT_DISTANCE:
                out.add((self.arm.link_names.get(pt[3], f'link {pt[3]}'), names[pt[2]]))
        return out

    def held_contacts(self, names: dict[int, str] | None = None) -> list[str]:
        """What the parcel in the cup touches now besides the cup, as 'box->name' (names:
        body -> name), for diagnostics."""
        box = self.held
        if box is None:
            return []
        names = names or {}
        return sorted({f'{box}->{names.get(pt[2], f"body {pt[2]}")}'
                       for pt in pb.getContactPoints(bodyA=self._body(box),
                                                     physicsClientId=self.world.client)
                       if pt[2] != self.arm.body})

    @property
    def held(self) -> str | None:
        """The id of the parcel in the suction cup, if any."""
        if self.arm is None or self.arm.held is None:
            return None
        return next((i for i, (_, b) in self.on_conveyor.items() if b == self.arm.held),
                    next((i for i, r in self.parcels.items() if r.body == self.arm.held), None))

    def at_pick_station(self) -> str | None:
        """The id of the parcel waiting at the pick station (arrived, not picked), if any."""
        self._need_arm()
        body = self.conveyor.at_station()
        return next((i for i, (_, b) in self.on_conveyor.items() if b == body), None)

    def file_parcel(self, box_id: str, container: int, planned_centre: np.ndarray,
                    planned_quat: np.ndarray) -> ParcelRecord:
        """A parcel off the conveyor (picked and let go) now belongs to `container` with its
        planned pose (container frame); its release pose is where it is now."""
        self._need_arm()
        spec, body = self.on_conveyor[box_id]
        self._check_new(spec, container)
        del self.on_conveyor[box_id]
        self.conveyor.take(body)
        pos, quat = self.world.poses([body])
        geom = self.containers[container]
        rec = ParcelRecord(spec, body, container, np.asarray(planned_centre, dtype=float),
                           np.asarray(planned_quat, dtype=float), geom.to_container(pos[0]),
                           geom.quat_to_container(quat[0]))
        self.parcels[box_id] = rec
        return rec

    def follow(self, trajectory, suction_on_time: float | None = None,
               suction_off_time: float | None = None, tracker=None) -> dict:
        """Track a sampled joint trajectory (t, positions, velocities, joint_names) with
        position control, one physics step at a time, switching suction at the given times.
        Returns the largest tracking error (rad), the id grasped, if any, and the arm's
        contacts (`arm_contacts`: each (link, obstacle) pair counted when it begins).

        With a bpp_arm ExecutionTracker, the joints are checked against the plan every
        JOINT_STATE_PERIOD, as the arm node checks each joint state the cell node publishes:
        a touch-down stops the trajectory there (`touchdown`: the measured joints), a failure
        stops it too (`failure`: why), and the arm holds where it is."""
        self._need_arm()
        names = list(trajectory.joint_names)
        order = [names.index(n) for n in self.arm_joint_names]
        dt = self.world.params.time_step
        steps = int(np.ceil(trajectory.duration / dt)) + 1
        grasped, worst = None, 0.0
        contacts: list[tuple[str, str]] = []
        touching: set[tuple[str, str]] = set()
        touchdown, failure = None, ''
        inverse = np.argsort(order)   # the cell's joint order -> the trajectory's (the tracker's)
        since = 0.0   # s since the tracker last saw the joints
        for k in range(steps):
            t = k * dt
            q, qd = trajectory.state_at(t)
            self.arm.set_joint_targets(np.asarray(q)[order], np.asarray(qd)[order])
            if suction_on_time is not None and grasped is None and t >= suction_on_time:
                grasped = self.set_suction(True)
                suction_on_time = None if grasped else suction_on_time
            if suction_off_time is not None and t >= suction_off_time:
                self.set_suction(False)
                suction_off_time = None
            self._advance_conveyor(dt)
            self.world.step(1)
            _, measured, velocity = self.arm.joint_states()
            worst = max(worst, float(np.abs(measured - np.asarray(q)[order]).max()))
            now = self.arm_contacts()
            contacts.extend(sorted(now - touching))   # each contact counted when it begins
            touching = now
            since += dt
            if tracker is not None and since >= JOINT_STATE_PERIOD - 1e-9:
                status = tracker.update(since, 1.0, measured[inverse], velocity[inverse], 0.0)
                since = 0.0
                if status.contact or status.failure:
                    touchdown = measured[inverse] if status.contact else None
                    failure = status.failure
                    self.arm.set_joint_targets(measured)
                    break
        return {'grasped': grasped, 'max_tracking_error': worst, 'steps': k + 1,
                'arm_contacts': contacts, 'touchdown': touchdown, 'failure': failure}

    def execute_plan(self, box_id: str, plan, container: int, centre: np.ndarray,
                     orientation: float | np.ndarray, execution=None, config=None) -> dict:
        """Arm mode: follow a bpp_arm PickPlacePlan for the parcel waiting at the pick
        station, then settle; the parcel is filed with its planned pose (container frame).

        With bpp_arm ExecutionSettings (`execution`) the cycle is the arm node's: tracked, a
        parcel that touches down early is let go there and the arm retreats
        (bpp_arm.planning.plan_retreat with `config`, to the plan's end); a tracking failure
        stops the arm where it is (`failure` says why). A parcel the arm still holds then is
        not filed and not settled (`settle` None): the caller takes it out, as the cell does
        with an arm failure; one already let go is filed and settled."""
        self._need_arm()
        if box_id not in self.on_conveyor:
            raise ValueError(f'parcel {box_id!r} is not on the conveyor')
        self._check_new(self.on_conveyor[box_id][0], container)
        limits = config.limits() if config is not None else None
        tracker = execution.tracker(plan, limits=limits) if execution is not None else None
        report = self.follow(plan.trajectory, plan.suction_on_time, plan.suction_off_time,
                             tracker)
        touched_at = report.pop('touchdown')   # the joints where it touched down, or None
        report['touchdown'] = touched_at is not None
        if touched_at is not None:
            from bpp_arm.planning import plan_retreat, PlanningError
            self.set_suction(False)
            try:
                retreat = plan_retreat(touched_at, plan.transfer_tcp_z,
                                       plan.waypoints['end'], config)
                after = self.follow(retreat.trajectory,
                                    tracker=execution.tracker(retreat, False, limits=limits))
                report['arm_contacts'] += after['arm_contacts']
                report['max_tracking_error'] = max(report['max_tracking_error'],
                                                   after['max_tracking_error'])
                report['failure'] = after['failure']
            except PlanningError as exc:
                report['failure'] = f'released on touch-down, then the retreat could not be ' \
                                    f'planned: {exc}'
        # A parcel the arm still holds after a failure is not filed: the caller takes it out,
        # as the cell does with an arm failure. One let go (on time or on a touch-down) is.
        if report['failure'] and self.held == box_id:
            report['settle'] = None
            return report
        self.set_suction(False)
        if report['grasped'] == box_id:
            planned = np.asarray(orientation, dtype=float)
            if planned.ndim == 0:
                planned = rotation_matrices(quat_from_yaw(float(planned)))[0]
            self.file_parcel(box_id, container, centre, quat_from_matrix(planned))
        report['settle'] = self.settle(release_height=0.0)
        return report

    @property
    def arm_joint_names(self) -> list[str]:
        from bpp_sim.physics.robot import JOINT_NAMES
        return list(JOINT_NAMES)

    # -- sensing -----------------------------------------------------------------------------

    def container_from_optical(self, container: int) -> np.ndarray:
        """4x4 pose of container `container`'s camera optical frame in the container frame."""
        return np.linalg.inv(self.containers[container].world_from_container()) \
            @ self.cameras[container].pose_world()

    def camera_info(self, container: int) -> dict:
        return self.cameras[container].camera_info(frame_id=f'container_{container}_camera_'
                                                   'optical_frame')

    def render_depth(self, container: int, rng: np.random.Generator | None = None,
                     rgb: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """The container camera's metric depth (H, W) float32 (NaN invalid), RGB if asked."""
        return self.cameras[container].render(self.world, rng=rng, rgb=rgb)

    def observe(self, container: int, grid_shape: tuple[int, int], cell_size: float,
                rng: np.random.Generator | None = None, occlusion: str = 'ray-bound',
                min_coverage: float = 0.3) -> ObservedHeightmap:
        """Render the container's depth and turn it into a heightmap (metres) on the grid."""
        depth, _ = self.render_depth(container, rng=rng)
        cam, geom = self.cameras[container], self.containers[container]
        return heightmap_from_depth(depth, cam.camera_info()['k'],
                                    self.container_from_optical(container), grid_shape,
                                    cell_size, geom.height, occlusion=occlusion,
                                    min_coverage=min_coverage)

    def render_view(self, width: int = 640, height: int = 480,
                    distance: float | None = None) -> np.ndarray:
        """An RGB picture of the whole cell from an oblique viewpoint (H, W, 3) uint8."""
        corners = np.concatenate([g.to_world(np.array([[0.0, 0.0, 0.0], [g.length, g.width, 0.0]]))
                                  for g in self.containers])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        target = (lo + hi) / 2 + [0.0, 0.0, self.containers[0].height / 2]
        if self.arm is not None:
            target = (target + self.arm.base_position) / 2
        distance = distance or 1.5 + 1.3 * float(np.linalg.norm(hi[:2] - lo[:2]))
        view = pb.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw=-30.0,
                                                    pitch=-62.0, roll=0.0, upAxisIndex=2)
        proj = pb.computeProjectionMatrixFOV(45.0, width / height, 0.05, 20.0)
        _, _, rgba, _, _ = pb.getCameraImage(width, height, view, proj,
                                             renderer=pb.ER_TINY_RENDERER,
                                             flags=pb.ER_NO_SEGMENTATION_MASK,
                                             physicsClientId=self.world.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
