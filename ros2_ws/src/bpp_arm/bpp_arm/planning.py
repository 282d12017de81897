"""Pick-and-place plans for the UR10: waypoints, straight Cartesian lines, ruckig timing.

Everything is in the UR `base` frame (the DH base, see bpp_arm.kinematics). The TCP is the
suction cup's face, `tcp_offset` metres along tool0's z; the tool points straight down. The
parcel is held by its top-face centre, so the TCP goes to the top-face centre at the pick
(the parcel on the conveyor) and at the place (the parcel's top at its planned pose).

Phases, each timed by ruckig from rest to rest:

    approach  joint move to above the pick, then a straight line down to the parcel's top
    pick      suction on, dwell
    lift      straight up to the transfer height
    transfer  joint move to above the place at the transfer height
    descend   straight down to the place
    release   suction off, dwell
    retreat   straight up to the transfer height, then a joint move to q_end (default q_start)

The transfer height keeps the parcel's bottom `clearance` above `obstacle_top_z` (the walls or
stacked parcels of the container it goes into: the caller takes it from the container pose and
its heightmap, see `obstacle_top_from_heightmap`) all the way, and above each of `obstacles`
(footprints with a top, e.g. the cell's other containers: bpp_arm.layout) wherever the parcel
passes over one. A joint-space transfer sags between its ends, so the sampled motion is checked
and the height raised until it clears.

With a planning scene (`bpp_arm.collision.PlanningScene`: every container of the layout, their
stacks, the conveyor, the pedestal, the floor) every plan is checked sample by sample for the
arm's links, the suction tool and the held parcel; one that collides is replaced by the next
alternative (the wrist turned by pi, the whole cycle on the wrist-flipped IK branch, higher
transfers, a via point above the container's middle, the other IK branches) and when none
clears, a CollisionError names the link, the obstacle and the phase of the first plan.

Nothing here moves anything: a plan that cannot be made raises PlanningError first.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
import time
from typing import Sequence

import numpy as np

from bpp_arm.kinematics import (
    forward, HOME, inverse_batch, inverse_nearest, nearest_within_limits, robot_params,
    tool_down_pose,
)
from bpp_arm.timing import (
    check_limits, concatenate, hold, MotionLimits, SampledTrajectory, time_joint_motion,
    reversed_motion, time_path, TimingError,
)

PHASES: tuple[str, ...] = ('approach', 'pick', 'lift', 'transfer', 'descend', 'release',
                           'retreat')
# Largest shortfall of a joint-space transfer below the clearance fixed by lifting higher (m).
MAX_TRANSFER_SAG = 0.25


class PlanningError(RuntimeError):
    """No valid plan (unreachable pose, joint limits, singular path, bad input, every
    alternative colliding: CollisionError)."""


@dataclass(frozen=True)
class Obstacle:
    """Something the held parcel must pass above during the transfer: an axis-aligned
    footprint in base (lo, hi: x, y corners, m) up to top_z (base z, m)."""

    lo: tuple[float, float]
    hi: tuple[float, float]
    top_z: float
    name: str = ''


@dataclass(frozen=True)
class PickPlaceConfig:
    """Tunable geometry and limits of a pick-and-place (SI units)."""

    robot: str = 'ur10'
    # Suction cup face along tool0's z (m).
    tcp_offset: float = 0.0
    # Straight approach above the pick (m); also the least lift above pick and place.
    approach_height: float = 0.10
    # Parcel bottom above walls / stack during the transfer (m).
    clearance: float = 0.05
    # Suction build-up before the lift and release time before the retreat (s).
    pick_dwell: float = 0.2
    release_dwell: float = 0.2
    # Straight-line (Cartesian) motion limits (m/s, m/s^2, m/s^3).
    linear_velocity: float = 1.0
    linear_acceleration: float = 4.0
    linear_jerk: float = 40.0
    # Joint limits: None = the robot's (anchors.md: acceleration 5 rad/s^2, jerk 1000 rad/s^3).
    acceleration: float | None = None
    jerk: float | None = None
    velocity_scale: float = 1.0
    # Trajectory sample period (s); the UR controller interpolates quintically between points.
    sample_dt: float = 0.02

    def limits(self) -> MotionLimits:
        return MotionLimits.for_robot(self.robot, self.acceleration, self.jerk,
                                      self.velocity_scale)


@dataclass
class PickPlacePlan:
    """A timed pick-and-place: what the physics cell and the arm node execute."""

    trajectory: SampledTrajectory
    # (name, t_start, t_end) in PHASES order, times from the trajectory start (s).
    phases: list[tuple[str, float, float]]
    suction_on_time: float
    suction_off_time: float
    robot: str
    tcp_offset: float
    transfer_tcp_z: float
    # Joint configurations at the key poses (rad).
    waypoints: dict[str, np.ndarray] = field(default_factory=dict)
    planning_time: float = 0.0
    # Which alternative it is (with a planning scene: how many were tried before it).
    variant: str = ''
    alternatives_tried: int = 0

    @property
    def duration(self) -> float:
        return self.trajectory.duration

    def phase_at(self, t: float) -> str:
        """The phase running at time t ('done' after the end)."""
        for name, start, end in self.phases:
            if t < end:
                return name
        return 'done'


def obstacle_top_from_heightmap(heightmap_m: np.ndarray, container_floor_z: float,
                                wall_height: float) -> float:
    """Highest z (base frame) a transfer passes over: the container walls or the stack.

    heightmap_m: stack heights above the container floor (m); container_floor_z: the floor's z
    in the base frame; wall_height: the walls' height above the floor.
    """
    stack = float(np.max(heightmap_m)) if np.size(heightmap_m) else 0.0
    return float(container_floor_z) + max(float(wall_height), stack)


def _as_point(name: str, value) -> np.ndarray:
    p = np.asarray(value, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise PlanningError(f'{name} must be 3 finite numbers (x, y, z in m), got {value!r}')
    return p


def _turn(xy: np.ndarray, yaw: float) -> np.ndarray:
    """A planar vector turned by yaw about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])


def grasp_in_parcel(grasp: Sequence[float], yaw: float) -> tuple[float, float]:
    """A grasp (the cup's point from the parcel's top-face centre, m) in a frame where the
    parcel lies at `yaw` (a container's, the parcel placed at that yaw in it) -> in the
    parcel's own frame: plan_pick_and_place's grasp_offset."""
    gx, gy = (float(v) for v in grasp)
    turned = _turn(np.array([gx, gy]), -float(yaw))
    return (float(turned[0]), float(turned[1]))


def _tool0_pose(tcp: np.ndarray, yaw: float, tcp_offset: float) -> np.ndarray:
    """tool0 pose that puts the TCP (tcp_offset along tool z, pointing down) at tcp."""
    pose = tool_down_pose(tcp, yaw)
    pose[:3, 3] = tcp - tcp_offset * pose[:3, 2]
    return pose


def _ik(name: str, tcp: np.ndarray, yaw: float, q_ref: np.ndarray, cfg: PickPlaceConfig
        ) -> np.ndarray:
    q = inverse_nearest(_tool0_pose(tcp, yaw, cfg.tcp_offset), q_ref, cfg.robot)
    if q is None:
        reach = robot_params(cfg.robot).reach
        raise PlanningError(
            f'no IK solution within the joint limits for the {name} pose: TCP at '
            f'({tcp[0]:.3f}, {tcp[1]:.3f}, {tcp[2]:.3f}) m in base, yaw {yaw:.3f} rad '
            f'(tcp_offset {cfg.tcp_offset} m; {cfg.robot} reach about {reach:.2f} m)')
    return q


def _phased(parts: list[tuple[str, SampledTrajectory]]
            ) -> tuple[SampledTrajectory, list[tuple[str, float, float]]]:
    """The parts end to end, with consecutive parts of one phase merged into one span."""
    trajectory = concatenate(parts)
    phases: list[tuple[str, float, float]] = []
    for name, start, end in trajectory.segments:
        if phases and phases[-1][0] == name:
            phases[-1] = (name, phases[-1][1], end)
        else:
            phases.append((name, start, end))
    trajectory.segments = list(phases)
    return trajectory, phases


def _timed(parts: list[tuple[str, SampledTrajectory]], limits: MotionLimits, what: str
           ) -> tuple[SampledTrajectory, list[tuple[str, float, float]]]:
    """The parts end to end (`_phased`), refused with a PlanningError when the joined
    trajectory breaks the limits."""
    trajectory, phases = _phased(parts)
    report = check_limits(trajectory, limits)
    if not report.ok:
        raise PlanningError(f'the timed {what} breaks the limits: '
                            + '; '.join(report.violations))
    return trajectory, phases


def _line(name: str, start_tcp: np.ndarray, end_tcp: np.ndarray, yaw: float,
          q_start: np.ndarray, cfg: PickPlaceConfig, limits: MotionLimits,
          exact_start: bool = True, branch: int | None = None) -> SampledTrajectory:
    """Straight TCP line at fixed orientation, from rest to rest, on one IK branch.

    exact_start: the line starts at q_start (which must solve the start pose); otherwise
    q_start is a reference and the line takes the branch nearest it that reaches along the
    whole line (the caller then moves to the line's first sample); branch: that IK branch
    only.

    The 1-DoF ruckig profile s(t) is mapped through IK; joint velocities and accelerations
    follow from dq/ds and d2q/ds2 (central differences) by the chain rule. When the joint
    limits are exceeded the line is slowed down (velocity x f, acceleration x f^2, ...).
    """
    length = float(np.linalg.norm(end_tcp - start_tcp))
    direction = (end_tcp - start_tcp) / length if length > 0 else np.zeros(3)
    start_pose = _tool0_pose(start_tcp, yaw, cfg.tcp_offset)
    wrist_3 = float(q_start[5])
    # Branch candidates from the two ends (all 8 there, cheap), nearest q_start first: the one
    # that holds q_start (same angles up to whole turns) when exact_start.
    ends = np.stack([start_pose, _tool0_pose(end_tcp, yaw, cfg.tcp_offset)])
    sols, valid = inverse_batch(ends, cfg.robot, wrist_3_default=wrist_3)
    gap = np.abs(np.angle(np.exp(1j * (sols[0] - q_start)))).max(axis=1)
    gap[~valid.all(axis=0)] = np.inf
    if exact_start:
        gap[gap > 1e-5] = np.inf
    if branch is not None:
        gap[np.arange(len(gap)) != branch] = np.inf
    candidates = [int(k) for k in np.argsort(gap) if np.isfinite(gap[k])]
    if not candidates:
        raise PlanningError(f'{name}: no IK branch reaches both ends of the straight line from '
                            f'{start_tcp.round(3).tolist()} to {end_tcp.round(3).tolist()} m')
    eps = 1e-4
    t, s, sd, sdd = time_path(length, cfg.linear_velocity, cfg.linear_acceleration,
                              cfg.linear_jerk, cfg.sample_dt)
    n = len(t)
    s_all = np.concatenate([s, s - eps, s + eps])
    poses = np.repeat(start_pose[None], 3 * n, axis=0)
    poses[:, :3, 3] += s_all[:, None] * direction
    for branch in candidates:
        sols, valid = inverse_batch(poses, cfg.robot, wrist_3_default=wrist_3, branch=branch)
        if valid.all():
            break
    else:
        raise PlanningError(f'{name}: the straight line from ({start_tcp.round(3).tolist()})'
                            f' to ({end_tcp.round(3).tolist()}) m leaves the workspace')
    q_mid, q_lo, q_hi = sols[:, 0].reshape(3, n, 6)
    # Whole turns: the first sample nearest q_start within the limits, then continuous.
    first = nearest_within_limits(q_mid[0], q_start, cfg.robot)
    if first is None:
        raise PlanningError(f'{name}: the line start is outside the joint limits')
    q_mid = np.unwrap(q_mid, axis=0)
    q_mid += first - q_mid[0]
    if not exact_start:
        # A joint that leaves its range along the line may fit a whole turn away (its range
        # is +-2 pi): the turn that fits nearest q_start.
        for j in range(6):
            col = q_mid[:, j]
            lo, hi = limits.position_lower[j], limits.position_upper[j]
            if col.min() >= lo and col.max() <= hi:
                continue
            fits = [k for k in (-2, -1, 1, 2) if col.min() + 2 * math.pi * k >= lo
                    and col.max() + 2 * math.pi * k <= hi]
            if fits:
                k = min(fits, key=lambda k: abs(col[0] + 2 * math.pi * k - q_start[j]))
                q_mid[:, j] += 2 * math.pi * k
    q_lo = q_mid + np.angle(np.exp(1j * (q_lo - q_mid)))
    q_hi = q_mid + np.angle(np.exp(1j * (q_hi - q_mid)))
    if np.any(q_mid < limits.position_lower) or np.any(q_mid > limits.position_upper):
        raise PlanningError(f'{name}: the straight line leaves the joint limits')
    if np.abs(np.diff(q_mid, axis=0)).max(initial=0.0) > 0.5:
        raise PlanningError(f'{name}: the straight line passes a singularity')
    dq = (q_hi - q_lo) / (2 * eps)
    ddq = (q_hi - 2 * q_mid + q_lo) / eps ** 2
    vel = dq * sd[:, None]
    acc = ddq * (sd ** 2)[:, None] + dq * sdd[:, None]
    if exact_start:
        q_mid[0] = q_start
    vel[0] = vel[-1] = acc[0] = acc[-1] = 0.0
    names = robot_params(cfg.robot).joint_names()
    segment = SampledTrajectory(names, t, q_mid, vel, acc)
    report = check_limits(segment, limits)
    if report.ok:
        return segment
    # Too fast for a joint: slow the whole line by f. Ruckig's profile with limits v f, a f^2,
    # j f^3 is the same profile in time t / f, so the samples only need re-timing.
    use = max(report.velocity_use, math.sqrt(report.acceleration_use))
    if math.isfinite(use) and use > 0:
        f = 1.0 / (use * 1.001)
        segment = SampledTrajectory(names, t / f, q_mid, vel * f, acc * f * f)
        report = check_limits(segment, limits)
        if report.ok:
            return segment
    raise PlanningError(f'{name}: the straight line cannot be timed within the joint limits '
                        f'({"; ".join(report.violations)})')


def _transfer_tcp(segment: SampledTrajectory, cfg: PickPlaceConfig) -> np.ndarray:
    """TCP positions (N, 3) over a sampled joint move (m)."""
    poses = forward(segment.positions, cfg.robot)
    return poses[:, :3, 3] + cfg.tcp_offset * poses[:, :3, 2]


def _obstacle_deficit(tcp: np.ndarray, obstacles, clearance: float, box_height: float,
                      parcel_radius: float) -> tuple[float, str]:
    """How far (m) the transfer's TCP comes below what the obstacles it passes over need (a
    parcel of parcel_radius around the TCP over the footprint: its bottom clearance above the
    top), and the name of the worst one; (-inf, '') when it clears them all."""
    worst, name = -math.inf, ''
    for ob in obstacles:
        over = ((tcp[:, 0] + parcel_radius >= ob.lo[0]) & (tcp[:, 0] - parcel_radius <= ob.hi[0])
                & (tcp[:, 1] + parcel_radius >= ob.lo[1])
                & (tcp[:, 1] - parcel_radius <= ob.hi[1]))
        if over.any():
            deficit = float(ob.top_z + clearance + box_height - tcp[over, 2].min())
            if deficit > worst:
                worst, name = deficit, ob.name
    return worst, name


@dataclass(frozen=True)
class _Variant:
    """One way of making the plan: the place yaw (either way round), the descend's IK branch
    (None: nearest the lift's), extra transfer height (m) and a via point (TCP, base)."""

    yaw: float
    branch: int | None = None
    extra_height: float = 0.0
    via: tuple[float, float, float] | None = None
    # The whole cycle, from the approach's straight line to the descend, on this IK branch:
    # the joint moves between branches are the approach and the retreat, without the parcel.
    cycle_branch: int | None = None

    def describe(self) -> str:
        parts = [f'yaw {self.yaw:.2f}']
        if self.branch is not None:
            parts.append(f'IK branch {self.branch}')
        if self.cycle_branch is not None:
            parts.append(f'cycle on IK branch {self.cycle_branch}')
        if self.extra_height:
            parts.append(f'transfer +{self.extra_height:.2f} m')
        if self.via is not None:
            parts.append('via ({:.2f}, {:.2f}, {:.2f})'.format(*self.via))
        return ', '.join(parts)


# kinematics.inverse_batch's branch bit of the wrist (branch = 4 * shoulder + 2 * wrist +
# elbow): branch ^ WRIST_BIT has the same shoulder and elbow, wrist 2 the other way round.
WRIST_BIT = 2


def _branch_of(pose: np.ndarray, q: np.ndarray, robot: str) -> int | None:
    """The IK branch (inverse_batch numbering) of joint positions q at tool0 pose `pose`."""
    sols, valid = inverse_batch(pose[None], robot, wrist_3_default=float(q[5]))
    gap = np.abs(np.angle(np.exp(1j * (sols[0] - q)))).max(axis=1)
    gap[~valid[0]] = np.inf
    k = int(np.argmin(gap))
    return k if gap[k] < 1e-4 else None


# A cycle on another IK branch than the start's: the approach's joint move (the branch
# change) ends this much (m) above the usual approach height.
CYCLE_APPROACH = 0.15

# Higher transfers tried (m above the lowest that clears) and how many plans at most.
HIGHER_TRANSFERS: tuple[float, ...] = (0.15, 0.30)
# 24 before the whole-cycle plans on the wrist-flipped branch (3 of them) came in among them.
MAX_ALTERNATIVES = 27


class CollisionError(PlanningError):
    """No plan clears the planning scene: `link` (an arm link, 'suction tool' or 'held
    parcel') hits `obstacle` in `phase` on the first plan tried."""

    def __init__(self, message: str, link: str, obstacle: str, phase: str,
                 tried: Sequence[tuple[str, str]] = ()) -> None:
        super().__init__(message)
        self.link, self.obstacle, self.phase = link, obstacle, phase
        # Every alternative tried: (its description, why it failed).
        self.tried = list(tried)


def plan_pick_and_place(pick_tcp, place_tcp, yaw: float, *, pick_yaw: float = 0.0,
                        box_height: float = 0.0, obstacle_top_z: float = -math.inf,
                        obstacles: Sequence[Obstacle] = (), parcel_radius: float = 0.0,
                        q_start=HOME, q_end=None,
                        config: PickPlaceConfig | None = None, scene=None,
                        box_size: tuple[float, float, float] | None = None,
                        check_first_move: bool = True,
                        max_alternatives: int = MAX_ALTERNATIVES,
                        cycle_branches: Sequence[int] | None = None,
                        place_branch: int | None = None,
                        grasp_offset: tuple[float, float] = (0.0, 0.0)) -> PickPlacePlan:
    """Plan and time a pick-and-place in the UR `base` frame.

    pick_tcp / place_tcp: TCP positions (m) at the pick (the parcel's top-face centre on the
    conveyor) and at the place (the top-face centre at its planned pose); yaw: the parcel's yaw
    at the place, pick_yaw its yaw at the pick (rad, about base z; the tool turns by the
    difference, either way round since a box is symmetric under a half turn); box_height:
    the parcel's height (m), hanging below the TCP; obstacle_top_z: highest wall or stack top
    the whole transfer clears (m, base frame: the container it goes into); obstacles: further
    footprints the transfer clears where the parcel (parcel_radius m around the TCP in x, y)
    passes over them (the cell's other containers, CellLayout.transfer_obstacles);
    q_start / q_end: joint positions at the start and the end (default: q_end = q_start).

    scene: a `bpp_arm.collision.PlanningScene`; every sample of the plan is then checked for
    the arm's links, the tool and the held parcel (box_size: its length, width along the
    pick yaw, and height, m; default a point of box_height) against the scene, and the planner
    tries its alternatives (the wrist turned by pi, descending on `cycle_branches`, higher
    transfers, a via point, the other IK branches) until one clears; when none does,
    a CollisionError names the link, the obstacle and the phase. Raises PlanningError before
    anything moves. A q_start itself in collision (a failed goal left the arm touching
    something) is left straight up first, the TCP to the clearance above every container's
    walls and stack, checked from its first clear sample on; with check_first_move false the
    first joint move (from q_start toward the pick) is not checked instead. max_alternatives:
    how many plans at most (a quick check of a candidate tries fewer). cycle_branches: IK
    branches on which the whole cycle (the approach's line, pick, lift, transfer, descend) is
    tried right after the turned wrist, the branch changes then falling in the approach and
    the retreat, without the parcel (default: the first plan's pick branch with its wrist
    flipped; () for none). place_branch: the IK branch known to reach the place (a
    reachability map's): the plans descending on it are tried first.

    grasp_offset: where the cup holds the parcel, from its top-face centre in the parcel's own
    frame (m; x along the side the yaws measure): the cup picks at that point of the waiting
    parcel and sets it down with the parcel's centre at place_tcp. A cup off the centre lets
    the wrist and the tool stay clear of a wall or a taller neighbour that a narrow parcel's
    centre is too close to. The plans turned the other way round set the cup down at the
    mirrored point (the parcel ends in the same footprint).
    """
    started = time.perf_counter()
    cfg = config or PickPlaceConfig()
    robot_params(cfg.robot)
    pick, place = _as_point('pick_tcp', pick_tcp), _as_point('place_tcp', place_tcp)
    q0 = np.asarray(q_start, dtype=float)
    q_final = q0 if q_end is None else np.asarray(q_end, dtype=float)
    for label, q in (('q_start', q0), ('q_end', q_final)):
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise PlanningError(f'{label} must be 6 finite joint positions, got {q!r}')
    for label, value in (('yaw', yaw), ('pick_yaw', pick_yaw)):
        if not math.isfinite(value):
            raise PlanningError(f'{label} must be finite, got {value}')
    if not (box_height >= 0 and math.isfinite(box_height)):
        raise PlanningError(f'box_height must be >= 0 m, got {box_height}')
    if math.isnan(obstacle_top_z):
        raise PlanningError('obstacle_top_z is NaN')
    if not (parcel_radius >= 0 and math.isfinite(parcel_radius)):
        raise PlanningError(f'parcel_radius must be >= 0 m, got {parcel_radius}')
    obstacles = tuple(obstacles)
    for ob in obstacles:
        if not all(math.isfinite(v) for v in (*ob.lo, *ob.hi, ob.top_z)):
            raise PlanningError(f'obstacle {ob.name!r} must have finite corners and top, got '
                                f'{ob!r}')
    limits = cfg.limits()
    lower, upper = limits.position_lower, limits.position_upper
    for label, q in (('q_start', q0), ('q_end', q_final)):
        if np.any(q < lower) or np.any(q > upper):
            raise PlanningError(f'{label} is outside the joint limits: {q.round(4).tolist()}')
    size = None
    if scene is not None:
        size = tuple(float(v) for v in (box_size if box_size is not None
                                        else (0.0, 0.0, box_height)))
        if len(size) != 3 or not all(math.isfinite(v) and v >= 0 for v in size):
            raise PlanningError(f'box_size must be 3 sizes >= 0 m, got {box_size!r}')

    grasp = tuple(float(v) for v in grasp_offset)
    if len(grasp) != 2 or not all(math.isfinite(v) for v in grasp):
        raise PlanningError(f'grasp_offset must be 2 finite offsets (m), got {grasp_offset!r}')
    ctx = _Context(pick, place, pick_yaw, box_height, obstacle_top_z, obstacles,
                   parcel_radius, q0, q_final, cfg, limits,
                   robot_params(cfg.robot).joint_names(), cycle_branches, place_branch, grasp)
    first = ctx.first_variant(yaw)
    if scene is None:
        plan = ctx.build(first)
        plan.planning_time = time.perf_counter() - started
        return plan

    if check_first_move and scene.check(q0[None]) is not None:
        # A start in collision (a failed goal left the arm touching something, low in a
        # container): straight up out of it first, the way it came down, then the plan.
        escape = _escape(q0, scene, cfg, limits, ctx.names)
        rest = plan_pick_and_place(
            pick, place, yaw, pick_yaw=pick_yaw, box_height=box_height,
            obstacle_top_z=obstacle_top_z, obstacles=obstacles, parcel_radius=parcel_radius,
            q_start=escape.positions[-1], q_end=q_final, config=cfg, scene=scene,
            box_size=size, max_alternatives=max_alternatives, cycle_branches=cycle_branches,
            place_branch=place_branch, grasp_offset=grasp)
        plan = _after(escape, rest, q0)
        plan.planning_time = time.perf_counter() - started
        return plan
    tried: list[tuple[_Variant, str]] = []
    collisions = []
    # check_first_move false: the first joint move, out of the start toward the pick, is not
    # checked; everything after it is.
    for variant in ctx.alternatives(first, scene):
        if len(tried) >= max_alternatives:
            break
        try:
            plan = ctx.build(variant, allow_branch_change=True)
        except PlanningError as exc:
            tried.append((variant, str(exc)))
            continue
        skip = 0
        if not check_first_move:
            skip = int(np.searchsorted(plan.trajectory.t, ctx.first_move_duration))
        hit = scene.check(plan.trajectory.positions[skip:], size,
                          parcel_modes(plan)[skip:], grasp_offset=grasp)
        if hit is None:
            plan.planning_time = time.perf_counter() - started
            plan.alternatives_tried = len(tried)
            return plan
        hit = replace(hit, sample=hit.sample + skip)
        phase = plan.phase_at(float(plan.trajectory.t[hit.sample]))
        collisions.append((hit, phase))
        tried.append((variant, f'{hit.describe()} in the {phase}'))
    if not collisions:
        raise PlanningError(tried[0][1] if tried else 'no plan')
    hit, phase = collisions[0]
    raise CollisionError(
        f'every plan collides: the {hit.body} hits the {hit.obstacle} in the {phase} '
        f'({hit.describe()}); {len(tried)} alternatives tried: '
        + '; '.join(f'[{v.describe()}] {why}' for v, why in tried[1:4])
        + (' ...' if len(tried) > 4 else ''), hit.body, hit.obstacle, phase,
        [(v.describe(), why) for v, why in tried])


def _escape(q0: np.ndarray, scene, cfg: PickPlaceConfig, limits: MotionLimits,
            names: list[str]) -> SampledTrajectory:
    """Straight up from a start in collision until the TCP is the clearance above every
    container's walls and stack, checked from its first sample clear of the scene on (before
    that the arm is leaving what it touches)."""
    to_line, up, _ = _straight_up(q0, scene.top_z() + cfg.clearance, cfg, limits, names)
    escape = concatenate([('approach', to_line), ('approach', up)])
    q = escape.positions
    first = next((i for i in range(0, len(q), 4) if scene.check(q[i:i + 1]) is None), None)
    if first is None:
        hit = scene.check(q[-1:])
        raise CollisionError(
            f'the arm starts in collision and going straight up does not clear it: the '
            f'{hit.body} still meets the {hit.obstacle} at the top', hit.body, hit.obstacle,
            'approach', [])
    hit = scene.check(q[first:])
    if hit is not None:
        raise CollisionError(
            f'the arm starts in collision and going straight up out of it the {hit.body} '
            f'hits the {hit.obstacle} ({hit.describe()})', hit.body, hit.obstacle, 'approach',
            [])
    return escape


def _after(escape: SampledTrajectory, plan: PickPlacePlan, q0: np.ndarray) -> PickPlacePlan:
    """The plan preceded by the escape, both in its approach phase."""
    d = escape.duration
    trajectory = concatenate([('approach', escape), ('plan', plan.trajectory)])
    phases = [(name, 0.0 if i == 0 else start + d, end + d)
              for i, (name, start, end) in enumerate(plan.phases)]
    trajectory.segments = list(phases)
    return replace(plan, trajectory=trajectory, phases=phases,
                   suction_on_time=plan.suction_on_time + d,
                   suction_off_time=plan.suction_off_time + d,
                   waypoints={**plan.waypoints, 'start': q0, 'escaped': escape.positions[-1]},
                   variant=f'straight up out of a collision first, then {plan.variant}')


def parcel_modes(plan: PickPlacePlan) -> np.ndarray:
    """Per sample of a plan: 0 not held, 1 held in the transfer, 2 held while lifted off the
    belt or set down (bpp_arm.collision.PlanningScene.check's parcel_mode)."""
    t = plan.trajectory.t
    mode = np.zeros(len(t), dtype=np.int8)
    for name, start, end in plan.phases:
        m = {'lift': 2, 'transfer': 1, 'descend': 2}.get(name)
        if m:
            lo, hi = np.searchsorted(t, [start - 1e-9, end + 1e-9])
            mode[lo:hi] = np.maximum(mode[lo:hi], m) if m == 2 else m
    return mode


class _Context:
    """What every variant of one pick-and-place shares."""

    def __init__(self, pick, place, pick_yaw, box_height, obstacle_top_z, obstacles,
                 parcel_radius, q0, q_final, cfg, limits, names,
                 cycle_branches: Sequence[int] | None = None,
                 place_branch: int | None = None,
                 grasp: tuple[float, float] = (0.0, 0.0)) -> None:
        # The cup's points: at the pick, the parcel's top-face centre plus the grasp offset
        # turned by the pick yaw; at the place, by each variant's yaw (place_at).
        self.grasp = np.array(grasp, dtype=float)
        self.place_centre = place
        pick = pick + np.append(_turn(self.grasp, pick_yaw), 0.0)
        self.pick, self.pick_yaw = pick, pick_yaw
        self.box_height, self.obstacle_top_z = box_height, obstacle_top_z
        # The parcel reaches this far around the cup in x, y.
        self.obstacles = obstacles
        self.parcel_radius = parcel_radius + float(np.hypot(*self.grasp))
        self.q0, self.q_final, self.cfg, self.limits = q0, q_final, cfg, limits
        self.names = names
        self.first_move_duration = 0.0
        # Transfer height: above both ends by the approach height, the parcel's bottom above
        # the walls and the stack by the clearance.
        self.transfer_z = max(pick[2] + cfg.approach_height, place[2] + cfg.approach_height,
                              obstacle_top_z + cfg.clearance + box_height)
        self.above_pick = np.array([pick[0], pick[1], pick[2] + cfg.approach_height])
        q_above_pick = _ik('above-pick', self.above_pick, pick_yaw, q0, cfg)
        self.q_pick = _ik('pick', pick, pick_yaw, q_above_pick, cfg)
        self.approach_line = _line('approach', self.above_pick, pick, pick_yaw, q_above_pick,
                                   cfg, limits, exact_start=False)
        self.q_above_pick = self.approach_line.positions[0]
        self.q_lift_guess = _ik('lift', np.array([pick[0], pick[1], self.transfer_z]),
                                pick_yaw, self.q_pick, cfg)
        # The branch the first plan picks on, and the cycle branches tried after it (its wrist
        # flipped: the same shoulder and elbow, wrist 2 the other way round).
        self.pick_branch = _branch_of(_tool0_pose(pick, pick_yaw, cfg.tcp_offset),
                                      self.q_pick, cfg.robot)
        self.cycle_branches: tuple[int, ...] = () if cycle_branches is None else tuple(
            int(b) for b in cycle_branches)
        if cycle_branches is None and self.pick_branch is not None:
            self.cycle_branches = (self.pick_branch ^ WRIST_BIT,)
        self._approaches: dict[int, SampledTrajectory] = {}
        self.place_branch = None if place_branch is None else int(place_branch)

    def _approach_on(self, branch: int) -> SampledTrajectory:
        """The approach's straight line down to the pick on IK branch `branch` (whole turns
        nearest the start's joints)."""
        line = self._approaches.get(branch)
        if line is None:
            cfg = self.cfg
            high = self.above_pick + np.array([0.0, 0.0, CYCLE_APPROACH])
            sols, valid = inverse_batch(_tool0_pose(high, self.pick_yaw, cfg.tcp_offset)[None],
                                        cfg.robot, wrist_3_default=float(self.q0[5]),
                                        branch=branch)
            if not valid[0, 0]:
                raise PlanningError(f'approach: IK branch {branch} does not reach above the '
                                    f'pick')
            ref = nearest_within_limits(sols[0, 0], self.q0, cfg.robot)
            if ref is None:
                raise PlanningError(f'approach: IK branch {branch} above the pick is outside '
                                    f'the joint limits')
            # The joint move onto another branch swings the tool: it ends CYCLE_APPROACH
            # higher, clear of the parcel waiting below, and the line comes down from there.
            start = self.above_pick + np.array([0.0, 0.0, CYCLE_APPROACH])
            line = _line('approach', start, self.pick, self.pick_yaw, ref, cfg,
                         self.limits, exact_start=False, branch=branch)
            self._approaches[branch] = line
        return line

    def place_at(self, yaw: float) -> np.ndarray:
        """The cup's point at the place with the parcel at `yaw`."""
        return self.place_centre + np.append(_turn(self.grasp, yaw), 0.0)

    def first_variant(self, yaw: float) -> _Variant:
        """The place yaw, either way round: the one with the smaller wrist turn."""
        cfg = self.cfg
        options = []
        for place_yaw in (yaw, yaw + math.pi):
            place = self.place_at(place_yaw)
            q = inverse_nearest(_tool0_pose(np.array([place[0], place[1], self.transfer_z]),
                                            place_yaw, cfg.tcp_offset), self.q_lift_guess,
                                cfg.robot)
            if q is not None:
                options.append((float(np.abs(q - self.q_lift_guess).max()), place_yaw))
        if not options:
            place = self.place_at(yaw)
            _ik('place', place, yaw, self.q_lift_guess, cfg)
            _ik('above-place', np.array([place[0], place[1], self.transfer_z]), yaw,
                self.q_lift_guess, cfg)
        place_yaw = min(options)[1]
        # The place itself, before any timing: its own clear reason when out of reach.
        _ik('place', self.place_at(place_yaw), place_yaw, self.q_lift_guess, cfg)
        return _Variant(place_yaw)

    def alternatives(self, first: _Variant, scene):
        """The variants in the order tried: as planned, the wrist turned by pi, descending
        on each of cycle_branches (the branch changed in the transfer, each way round; the
        whole cycle on it, each way round, then 0.15 m higher), higher transfers, through a
        via point above the middle of the container the place is in, then every other IK
        branch that reaches the place (each way round). With a place_branch (the branch a
        reachability map says reaches the place), the plans that descend on it come first."""
        other = first.yaw + math.pi if first.yaw < math.pi else first.yaw - math.pi
        seen: set[_Variant] = set()
        for v in self._alternatives(first, other, scene):
            if v not in seen:
                seen.add(v)
                yield v

    def _alternatives(self, first: _Variant, other: float, scene):
        up = HIGHER_TRANSFERS[0]

        def on(b: int):
            """Descending on branch b: the branch changed in the transfer (0.15 m higher),
            then the whole cycle on it."""
            for place_yaw in (first.yaw, other):
                yield _Variant(place_yaw, branch=int(b), extra_height=up)
            for place_yaw in (first.yaw, other):
                yield _Variant(place_yaw, cycle_branch=int(b))
            yield _Variant(first.yaw, cycle_branch=int(b), extra_height=up)

        if self.place_branch is not None and self.place_branch != self.pick_branch:
            yield from on(self.place_branch)
        yield first
        yield _Variant(other)
        for branch in self.cycle_branches:
            yield from on(branch)
        for extra in HIGHER_TRANSFERS:
            yield _Variant(first.yaw, extra_height=extra)
        lay = scene.layout
        k = lay.container_at(self.place_centre)
        if k is not None:
            mid = lay.container_to_base(np.array([lay.container_size[0] / 2,
                                                  lay.container_size[1] / 2, 0.0]), k)
            via = (float(mid[0]), float(mid[1]), float(self.transfer_z + up))
            yield _Variant(first.yaw, extra_height=up, via=via)
        sols, valid = inverse_batch(_tool0_pose(self.place_at(first.yaw), first.yaw,
                                                self.cfg.tcp_offset)[None], self.cfg.robot)
        for branch in np.flatnonzero(valid[0]).tolist():
            for place_yaw in (first.yaw, other):
                yield _Variant(place_yaw, branch=int(branch), extra_height=up)

    def build(self, v: _Variant, allow_branch_change: bool = False) -> PickPlacePlan:
        cfg, limits, names = self.cfg, self.limits, self.names
        pick, place, pick_yaw = self.pick, self.place_at(v.yaw), self.pick_yaw
        place_yaw = v.yaw
        transfer_z = self.transfer_z + v.extra_height
        approach_line, q_above_pick, q_pick = self.approach_line, self.q_above_pick, self.q_pick
        if v.cycle_branch is not None:
            approach_line = self._approach_on(v.cycle_branch)
            q_above_pick, q_pick = approach_line.positions[0], approach_line.positions[-1]
        target_clear = self.obstacle_top_z + cfg.clearance + self.box_height
        for _ in range(6):
            top_pick = np.array([pick[0], pick[1], transfer_z])
            top_place = np.array([place[0], place[1], transfer_z])
            if v.cycle_branch is None and abs(transfer_z - self.above_pick[2]) < 1e-9:
                lift = reversed_motion(approach_line)
            else:
                lift = _line('lift', pick, top_pick, pick_yaw, approach_line.positions[-1],
                             cfg, limits)
            q_lift = lift.positions[-1]
            if v.branch is None:
                _ik('above-place', top_place, place_yaw, q_lift, cfg)
            descend = _line('descend', top_place, place, place_yaw, q_lift, cfg, limits,
                            exact_start=False,
                            branch=v.branch if v.cycle_branch is None else v.cycle_branch)
            q_top_place = descend.positions[0]
            try:
                if v.via is None:
                    transfer = time_joint_motion(q_lift, q_top_place, limits, cfg.sample_dt,
                                                 names)
                else:
                    q_via = _ik('via', np.asarray(v.via, float), pick_yaw, q_lift, cfg)
                    transfer = concatenate([
                        ('transfer', time_joint_motion(q_lift, q_via, limits, cfg.sample_dt,
                                                       names)),
                        ('transfer', time_joint_motion(q_via, q_top_place, limits,
                                                       cfg.sample_dt, names))])
            except TimingError as exc:
                raise PlanningError(f'transfer: {exc}') from None
            tcp = _transfer_tcp(transfer, cfg)
            sag = target_clear - float(tcp[:, 2].min())
            passed, passed_name = _obstacle_deficit(tcp, self.obstacles, cfg.clearance,
                                                    self.box_height, self.parcel_radius)
            deficit = max(sag, passed)
            if deficit <= 1e-3:
                break
            if sag > MAX_TRANSFER_SAG:
                if allow_branch_change:
                    break   # the collision check judges the sweep
                # Not a sag a higher transfer fixes: the descend needs another IK branch
                # (wrist or elbow flip) and the joint move between branches sweeps the tool
                # down.
                raise PlanningError(
                    f'transfer: the joint move to the place branch would sweep the parcel '
                    f'{sag:.2f} m below the clearance (IK branch change; place out of the '
                    f'comfortable workspace)')
            transfer_z += deficit + 0.01
        else:
            what = f'{passed_name} (passed over)' if passed >= sag else \
                f'obstacles up to z={self.obstacle_top_z:.3f} m'
            raise PlanningError(f'transfer: cannot clear {what} (the joint move stays '
                                f'{deficit:.3f} m below the clearance)')

        q_place = descend.positions[-1]
        retreat_line = reversed_motion(descend)
        try:
            to_above_pick = time_joint_motion(self.q0, q_above_pick, limits,
                                              cfg.sample_dt, names)
            self.first_move_duration = to_above_pick.duration
            to_end = time_joint_motion(retreat_line.positions[-1], self.q_final, limits,
                                       cfg.sample_dt, names)
        except TimingError as exc:
            raise PlanningError(str(exc)) from None

        parts = [('approach', to_above_pick), ('approach', approach_line),
                 ('pick', hold(approach_line.positions[-1], cfg.pick_dwell, names)),
                 ('lift', lift), ('transfer', transfer), ('descend', descend),
                 ('release', hold(q_place, cfg.release_dwell, names)),
                 ('retreat', retreat_line), ('retreat', to_end)]
        trajectory, phases = _timed(parts, limits, 'plan')
        timing = {name: (start, end) for name, start, end in phases}
        return PickPlacePlan(
            trajectory=trajectory, phases=phases, suction_on_time=timing['pick'][0],
            suction_off_time=timing['release'][0], robot=cfg.robot, tcp_offset=cfg.tcp_offset,
            transfer_tcp_z=float(transfer_z),
            waypoints={'start': self.q0, 'above_pick': q_above_pick,
                       'pick': q_pick, 'above_place': q_top_place, 'place': q_place,
                       'end': self.q_final},
            variant=v.describe())


def _straight_up(q_now: np.ndarray, top_z: float, cfg: PickPlaceConfig,
                 limits: MotionLimits, names: list[str]
                 ) -> tuple[SampledTrajectory, SampledTrajectory, float]:
    """From the measured joints q_now, tool down at their TCP position and yaw: a small joint
    move onto the straight line (it takes out what a contact tilted), the line straight up to
    top_z (at least approach_height up), and the TCP's height at its top."""
    pose = forward(q_now, cfg.robot)
    tcp = pose[:3, 3] + cfg.tcp_offset * pose[:3, 2]
    yaw = math.atan2(pose[1, 0], pose[0, 0])
    top = np.array([tcp[0], tcp[1], max(float(top_z), tcp[2] + cfg.approach_height)])
    up = _line('retreat', tcp, top, yaw, q_now, cfg, limits, exact_start=False)
    try:
        to_line = time_joint_motion(q_now, up.positions[0], limits, cfg.sample_dt, names)
    except TimingError as exc:
        raise PlanningError(f'straight up: {exc}') from None
    return to_line, up, float(top[2])


def plan_retreat(q_now: np.ndarray, transfer_tcp_z: float, q_end: np.ndarray,
                 config: PickPlaceConfig | None = None) -> PickPlacePlan:
    """The rest of a cycle after the parcel touched down early (released where it stopped):
    the release dwell, straight up to transfer_tcp_z (at least approach_height), then a joint
    move to q_end. Starts from the measured joints q_now, tool down at their TCP position and
    yaw (a small joint move first takes out what the contact tilted). No suction events."""
    cfg = config or PickPlaceConfig()
    limits = cfg.limits()
    names = robot_params(cfg.robot).joint_names()
    q0 = np.asarray(q_now, dtype=float)
    q_final = np.asarray(q_end, dtype=float)
    for label, q in (('q_now', q0), ('q_end', q_final)):
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise PlanningError(f'{label} must be 6 finite joint positions, got {q!r}')
    to_line, up, top_z = _straight_up(q0, transfer_tcp_z, cfg, limits, names)
    try:
        to_end = time_joint_motion(up.positions[-1], q_final, limits, cfg.sample_dt, names)
    except TimingError as exc:
        raise PlanningError(f'retreat: {exc}') from None
    parts = [('release', hold(q0, cfg.release_dwell, names)), ('release', to_line),
             ('retreat', up), ('retreat', to_end)]
    trajectory, phases = _timed(parts, limits, 'retreat')
    return PickPlacePlan(trajectory=trajectory, phases=phases, suction_on_time=math.inf,
                         suction_off_time=math.inf, robot=cfg.robot, tcp_offset=cfg.tcp_offset,
                         transfer_tcp_z=top_z,
                         waypoints={'start': q0, 'above_place': up.positions[-1],
                                    'end': q_final})
