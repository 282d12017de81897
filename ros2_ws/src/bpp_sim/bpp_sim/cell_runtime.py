"""The simulated cell as the node graph sees it, without ROS: the physics cell in arm mode
stepped in simulated time, the trajectory its arm follows, the pick station, settling, and the
accounting of every parcel.

bpp_sim.cell_node turns messages into calls on a CellRuntime and publishes what it says through
the CellOutputs it implements. Everything that decides what happens in the world is here, so it
is tested without a ROS graph:
- stepping: how far the world may advance (bpp_sim.sim_time's modes) and why it waits (a
  barrier, the lockstep with the arm node, a goal, an outcome, the feed, the graph);
- the trajectory tracker (the UR controller's checks, interpolation against simulated time);
- the decision image: rendered once per parcel, when it waits at the pick station, the arm
  stands still out of every camera's view, nothing settles and the latest outcome is
  decision_delay old;
- exactly one outcome per parcel that arrives (placed, rejected invalid / no fit, fell,
  toppled, arm failed), the counts, and each container's utilization;
- container changes: a container is closed (its parcels leave with it) and an empty one takes
  its place, refused while the arm holds a parcel for it or one of its parcels settles;
- faults injected at run time;
- the input trace (bpp_sim.input_trace): every input with its simulated time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time
from typing import Callable, Protocol

import numpy as np

from bpp_sim.input_trace import InputTrace, trajectory_digest
from bpp_sim.sim_time import Barriers, barrier_times, Pacer, TimeMode, world_moving

# Arm settled at the end of a trajectory: within this of its last point (rad), this slow.
SETTLED_Q, SETTLED_QD = 0.005, 0.02
SETTLE_CAP = 2.0   # simulated s after a trajectory's end it counts as running at most
# Wall seconds between re-publications while the world waits (so late joiners and lost
# best-effort messages are covered, and the graph sees the clock is alive).
HOLD_REPUBLISH = 0.1
# Outcome statuses, in bpp_msgs/PlacementOutcome's numbering.
STATUSES = ('placed', 'rejected_no_fit', 'rejected_invalid', 'fell', 'toppled', 'arm_failed')
PHYSICS_STATUS = {'placed': 'placed', 'toppled': 'toppled', 'fallen': 'fell'}


def check_box(box_id: str, size: tuple[float, float, float], mass: float,
              container_size: tuple[float, float, float], known: set[str]) -> str:
    """Why a box cannot enter the cell ('' when it can)."""
    if not box_id:
        return 'invalid box: empty id'
    if box_id in known:
        return f'invalid box {box_id}: the id is already in this episode'
    if not all(math.isfinite(s) for s in size):
        return f'invalid box {box_id}: size {list(size)} is not finite'
    if min(size) <= 0:
        return f'invalid box {box_id}: size {list(size)} must be positive'
    if not math.isfinite(mass) or mass < 0:
        return f'invalid box {box_id}: mass {mass} must be >= 0 (0 = unknown)'
    # Only turns about z are executed (the suction cup holds the top face).
    fits = any(a <= container_size[0] and b <= container_size[1]
               for a, b in ((size[0], size[1]), (size[1], size[0])))
    if not fits or size[2] > container_size[2]:
        return (f'invalid box {box_id}: size {list(size)} is larger than every container '
                f'{list(container_size)}')
    return ''


@dataclass
class JointPath:
    """A JointTrajectory as plain data: joint names, each point's time from start (s),
    positions and velocities (in the names' order; velocities may be empty), and the header
    stamp (s; 0: start on arrival)."""

    names: list[str]
    times: list[float]
    positions: list[list[float]]
    velocities: list[list[float]]
    stamp: float = 0.0


class TrajectoryTracker:
    """Joint targets from the latest trajectory, by joint name, against simulated time."""

    def __init__(self, joint_names: list[str], limits=None) -> None:
        """limits: bpp_arm.timing.MotionLimits in joint_names' order (None: unchecked)."""
        self.names = list(joint_names)
        self.limits = limits
        self.t = None
        self.q = None
        self.finished = False
        self.barriers, self.late = Barriers(), 0.0
        self.lockstep = False   # the arm node acknowledges the joint states it acts on

    def load(self, path: JointPath, now: float, current: np.ndarray) -> str:
        """Take a new trajectory (replacing the current one); '' or why it was refused, with
        the UR controller's rules."""
        if sorted(path.names) != sorted(self.names):
            return f'joint_names {list(path.names)} must be exactly {self.names}'
        if not path.times:
            return 'no points'
        order = [list(path.names).index(n) for n in self.names]
        t = np.asarray(path.times, dtype=float)
        if np.any(np.diff(t) <= 0):
            return 'time_from_start must increase strictly'
        if any(len(p) != len(self.names) for p in path.positions):
            return 'every point needs a position for every joint'
        q = np.array(path.positions, dtype=float)[:, order]
        if not np.all(np.isfinite(q)):
            return 'positions must be finite'
        given = [len(v) for v in path.velocities]
        if any(n not in (0, len(self.names)) for n in given) or 0 < given.count(0) < len(given):
            return 'velocities must be empty or given for every joint in every point'
        if given[0]:
            qd = np.array(path.velocities, dtype=float)[:, order]
        else:
            qd = np.gradient(q, t, axis=0) if len(t) > 1 else np.zeros_like(q)
        if self.limits is not None:
            low, high = self.limits.position_lower, self.limits.position_upper
            outside = np.flatnonzero(np.any((q < low) | (q > high), axis=0))
            if len(outside):
                return f'positions outside the joint limits ({self.names[outside[0]]})'
            # The speed the points ask for between them (this controller interpolates
            # linearly, from where the arm is to a first point later than 0), and the given one.
            t_all = np.concatenate([[0.0], t]) if t[0] > 0 else t
            q_all = np.vstack([current, q]) if t[0] > 0 else q
            speed = np.abs(qd).max(axis=0)
            if len(t_all) > 1:
                implied = np.abs(np.diff(q_all, axis=0)) / np.diff(t_all)[:, None]
                speed = np.maximum(speed, implied.max(axis=0))
            over = np.flatnonzero(speed > self.limits.velocity * 1.05)
            if len(over):
                j = over[0]
                return (f'{self.names[j]} would move at {speed[j]:.2f} rad/s, over its limit '
                        f'{self.limits.velocity[j]:.2f} rad/s')
        qd[-1] = 0.0
        # Stamp 0: start now. A stamp ahead: start then (the arm node stamps its trajectories
        # a little ahead in simulated time). A stamp behind (it was in flight while the world
        # ran): start now, from rest, and say so (the cell node echoes the start).
        start, self.late = now, 0.0
        if path.stamp > 0:
            self.late = max(0.0, now - path.stamp)
            start = max(path.stamp, now)
        self.start = start
        # Interpolate from where the arm is to the first point when it starts later than 0.
        if t[0] > 0:
            t = np.concatenate([[0.0], t])
            q = np.vstack([current, q])
            qd = np.vstack([np.zeros(len(self.names)), qd])
        self.t, self.q, self.qd = t + start, q, qd
        self.barriers = Barriers(barrier_times(self.t, self.qd))
        self.max_error, self.warned, self.reported, self.finished = 0.0, False, False, False
        return ''

    def hold(self, q: np.ndarray, now: float) -> None:
        self.t, self.q = np.array([now]), np.asarray(q, float)[None]
        self.qd = np.zeros_like(self.q)
        self.barriers, self.late = Barriers(), 0.0
        self.max_error, self.warned, self.reported, self.finished = 0.0, False, False, False

    def active(self, now: float, q: np.ndarray, qd: np.ndarray) -> bool:
        """The arm is following the trajectory: before its end, or after it until the joints
        have settled on its last point (at most SETTLE_CAP s)."""
        if self.t is None or self.finished:
            return False
        if now <= self.t[-1]:
            return True
        settled = float(np.max(np.abs(np.asarray(q) - self.q[-1]))) < SETTLED_Q and \
            float(np.max(np.abs(qd))) < SETTLED_QD
        if settled or now > self.t[-1] + SETTLE_CAP:
            self.finished = True
        return not self.finished

    def target(self, now: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Joint positions and velocities the trajectory asks for at time now."""
        if self.t is None:
            return None
        if now >= self.t[-1]:
            return self.q[-1], self.qd[-1]
        i = int(np.clip(np.searchsorted(self.t, now, side='right') - 1, 0, len(self.t) - 2))
        a = (now - self.t[i]) / (self.t[i + 1] - self.t[i])
        q = self.q[i] + a * (self.q[i + 1] - self.q[i])
        return q, self.qd[i] + a * (self.qd[i + 1] - self.qd[i])


@dataclass(frozen=True)
class CellRuntimeParams:
    """Everything that shapes a CellRuntime (the cell node's parameters)."""

    container_size: tuple[float, float, float] = (1.2, 0.8, 0.8)
    n_containers: int = 1
    time_mode: TimeMode = field(default_factory=TimeMode)
    rates: dict = field(default_factory=lambda: {'clock': 20.0, 'joints': 100.0,
                                                 'parcels': 10.0, 'depth': 0.0})
    decision_delay: float = 0.5
    lockstep_timeout: float = 5.0
    settle_timeout: float = 3.0
    camera_width: int = 320
    camera_height: int = 240
    suction_reach: float = 0.04
    conveyor_length: float = 0.6
    conveyor_speed: float = 0.3
    # The UR10's links collide (and every contact is counted); False: ghosts, for
    # experiments only (it hides what a real arm would hit).
    arm_collisions: bool = True
    # Simulated seconds a container change takes (the arm waits; the world runs).
    change_duration: float = 10.0
    seed: int = 0
    input_trace: str = ''


@dataclass
class Plan:
    """Where the agent planned a box: container, centre (container frame, m), quaternion."""

    container: int
    centre: np.ndarray
    quat: np.ndarray


@dataclass
class Outcome:
    """What became of one box (bpp_msgs/PlacementOutcome as plain data)."""

    box_id: str
    status: str                  # one of STATUSES
    reason: str
    container: int
    stamp: float                 # simulated s
    plan: Plan | None = None
    settled: dict | None = None  # centre, quat (container frame), displacement, tilt


class CellOutputs(Protocol):
    """What the runtime publishes, at the instants it decides (the cell node implements it)."""

    def clock(self) -> None:
        """/clock at the simulated time now."""

    def joints(self) -> None:
        """The joint states now (the arm node acts on each)."""

    def parcels(self) -> None:
        """Every parcel's state and pose."""

    def state(self) -> None:
        """Each container's PackingState."""

    def outcome(self, outcome: Outcome) -> None:
        """One box's outcome."""

    def decision_images_gone(self) -> None:
        """The last decision images no longer show the cell: stop re-sending them."""

    def hold(self, wall: float) -> None:
        """The world waits (called on every tick of a wait): re-send what must be."""


class CellRuntime:
    """The simulated cell: see the module's docstring. `out` receives its publications;
    `feed_connected` / `lockstep_connected` say whether the conveyor / the arm node's
    acknowledgements are there (the node asks the graph); `log` has info / warning / error."""

    def __init__(self, params: CellRuntimeParams, out: CellOutputs, log,
                 feed_connected: Callable[[], bool] = lambda: False,
                 lockstep_connected: Callable[[], bool] = lambda: False) -> None:
        self.params = params
        self.mode = params.time_mode
        self.rates = dict(params.rates)
        self.out, self.log = out, log
        self.feed_connected, self.lockstep_connected = feed_connected, lockstep_connected
        self.container_size = tuple(float(v) for v in params.container_size)
        self.trace = InputTrace(params.input_trace)
        self.step_cpu = 0.0       # CPU seconds spent stepping (for the headroom figure)
        self.faults = {'depth_silent_until': 0.0, 'depth_corruption': 0.0, 'drop_held': -1.0,
                       'grasped_at': None, 'release_push': 0.0, 'joint_silent': 0.0,
                       'joint_silent_at': None, 'joint_silent_until': 0.0}
        self._build_cell(params.seed)
        self._start_clock()

    def _start_clock(self) -> None:
        """(Re)start the bookkeeping of simulated time: pacing, schedules, waits, figures."""
        sim, wall = self.cell.world.sim_time, time.monotonic()
        self.pacer = Pacer(self.mode, sim, wall)
        self._sim_due = {'clock': sim, 'joints': sim, 'parcels': sim, 'depth': sim}
        self._hold_due = 0.0
        self.acked = -math.inf          # latest joint-state stamp the arm node acted on
        self.arm_goal_running = False   # the arm node's latest acknowledgement was in a goal
        self.last_joint_stamp = -math.inf
        self.wait_since: float | None = None   # wall time the current wait began
        self.waiting = ''
        self.feed_open = True           # the conveyor's queue is not (yet) empty
        self.awaiting_feed = False      # sync: an outcome went out, the next spawn is due
        self.last_outcome_time = -math.inf
        self.decision_for: str | None = None    # station box the decision image was made for
        self.final_for = -math.inf              # outcome time the final image was made after
        self.decision_images_with_arm = 0
        # Real-time factor figures: (simulated, wall) seconds in all and while the arm moves.
        self.rtf_total = [0.0, 0.0]
        self.rtf_moving = [0.0, 0.0]
        self.hold_wall: dict[str, float] = {}
        self.first_wall = wall

    # -- world -------------------------------------------------------------------------------

    def _build_cell(self, seed: int) -> None:
        from bpp_arm.timing import MotionLimits
        from bpp_sim.physics.camera import CameraParams
        from bpp_sim.physics.cell import Cell, CellConfig
        from bpp_sim.physics.containers import ContainerGeometry
        from bpp_sim.physics.conveyor import ConveyorParams
        from bpp_sim.physics.render_process import DepthRenderer

        p = self.params
        length, width, height = self.container_size
        cfg = CellConfig(n_containers=p.n_containers,
                         container=ContainerGeometry(length=length, width=width,
                                                     height=height),
                         camera=CameraParams(width=p.camera_width, height=p.camera_height),
                         with_arm=True, arm_collisions=p.arm_collisions,
                         suction_reach=p.suction_reach,
                         conveyor=ConveyorParams(length=p.conveyor_length,
                                                 speed=p.conveyor_speed))
        self.cell = Cell(cfg)
        self.seed = seed
        self.renderer = DepthRenderer(self.cell, seed)
        self.depth_skipped = 0
        self.depth_arm_in_view = 0   # periodic images not taken: the arm was in view
        # As the UR controller: a trajectory over the UR10's position or speed limits is
        # refused with the reason.
        self.tracker = TrajectoryTracker(self.cell.arm_joint_names, MotionLimits.for_robot())
        self.tracker.hold(self.cell.arm.ready, self.cell.world.sim_time)
        self.station_box: str | None = None   # at (or on its way to) the pick station
        # The station box's (centre, quat) at the step it arrived there: its pick pose.
        self.station_pose: tuple[np.ndarray, np.ndarray] | None = None
        self.goal_pending: str | None = None  # its placement came, its trajectory not yet
        self.awaiting_outcome: str | None = None  # sync: its goal failed, its outcome is due
        self.trajectory_box: str | None = None  # the station box when a trajectory came
        self.settling: dict[str, float] = {}  # released box -> sim time of release
        self.planned: dict[str, Plan] = {}
        self.done: set[str] = set()
        self.known: set[str] = set()
        self.counts = {name: 0 for name in STATUSES}
        self.arrived = 0
        # The arm's contacts with walls, filed parcels, the conveyor, the pedestal: the pairs
        # touching now, those that began per box being handled, and how many in all.
        self.touching: set[tuple[str, str]] = set()
        self.arm_contact_log: dict[str, list[tuple[str, str]]] = {}
        self.arm_contacts_total = 0
        # Container changes: the id of the container in each slot (ids grow with age, as in
        # the packing env), the closed ones, and until when a change runs (simulated s).
        self.slot_ids = list(range(len(self.cell.containers)))
        self.next_container_id = len(self.slot_ids)
        self.closed: list[dict] = []
        self.changing_until = -math.inf

    @property
    def sim_time(self) -> float:
        return self.cell.world.sim_time

    def close(self) -> None:
        self.renderer.close()
        self.cell.close()
        self.trace.close()

    # -- fault injection ---------------------------------------------------------------------

    def inject_fault(self, name: str, value: float) -> None:
        """Arm a fault (the cell node's fault_* parameters, without the prefix)."""
        f = self.faults
        if name == 'depth_silent':
            f['depth_silent_until'] = time.monotonic() + value
        elif name == 'depth_corruption':
            f['depth_corruption'] = min(max(value, 0.0), 1.0)
        elif name == 'drop_held':
            f['drop_held'], f['grasped_at'] = value, None
        elif name == 'release_push':
            f['release_push'] = value
        elif name == 'joint_states_silent':
            f['joint_silent'], f['joint_silent_at'] = value, None
        else:
            raise ValueError(f'unknown fault {name!r}')
        self.log.warning(f'fault injected: fault_{name} = {value:g}')
        self.trace.record(self.sim_time, 'fault', name=f'fault_{name}', value=value)

    def depth_silent(self) -> bool:
        return time.monotonic() < self.faults['depth_silent_until']

    def joints_silent(self) -> bool:
        return time.monotonic() < self.faults['joint_silent_until']

    def _corrupt(self, depth: np.ndarray, noise_key: int) -> np.ndarray:
        share = self.faults['depth_corruption']
        if share <= 0:
            return depth
        depth = depth.copy()
        rng = np.random.default_rng([self.params.seed, noise_key, 1])
        bad = rng.random(depth.shape) < share
        half = rng.random(depth.shape) < 0.5
        depth[bad & half] = np.nan
        depth[bad & ~half] = 0.0
        depth[depth.shape[0] // 3] = np.nan   # a dead row
        return depth

    def _step_faults(self) -> None:
        """The armed faults that act at simulated times (checked with the joint states)."""
        f, now = self.faults, self.sim_time
        if f['drop_held'] >= 0 and self.cell.held is not None:
            if f['grasped_at'] is None:
                f['grasped_at'] = now
            elif now >= f['grasped_at'] + f['drop_held']:
                f['drop_held'] = -1.0
                box = self.cell.set_suction(False)
                self.log.warning(f'fault: suction lost, {box} dropped at t={now:.2f} s')
                if box is not None:
                    self._released(box)
        if f['joint_silent'] > 0 and f['joint_silent_at'] is not None and \
                now >= f['joint_silent_at']:
            f['joint_silent_until'] = time.monotonic() + f['joint_silent']
            f['joint_silent'], f['joint_silent_at'] = 0.0, None
            self.log.warning('fault: joint states stop')

    # -- stepping ----------------------------------------------------------------------------

    def tick(self) -> None:
        """Advance the world as far as the time mode allows and nothing makes it wait."""
        world = self.cell.world
        dt = world.params.time_step
        wall_start = time.monotonic()
        due = self.pacer.due(world.sim_time, wall_start)
        _, q, qd = self.cell.joint_states()
        moving_arm = self.tracker.active(world.sim_time, q, qd)
        sim_start, cpu_start = world.sim_time, time.process_time()
        wait = ''
        while True:
            wait = self.wait_reason()
            if wait or world.sim_time + dt > due + 1e-9:
                break
            # Free running: come up for air (services, acknowledgements) every 20 ms.
            if time.monotonic() - wall_start > 0.02:
                break
            target = self.tracker.target(world.sim_time)
            if target is not None:
                self.cell.set_joint_targets(*target)
            self.cell.step(dt)
            self._after_step(target)
        self.step_cpu += time.process_time() - cpu_start
        wall_end = time.monotonic()
        for figure in (self.rtf_total,) + ((self.rtf_moving,) if moving_arm else ()):
            figure[0] += world.sim_time - sim_start
            figure[1] += wall_end - wall_start
        self._waiting(wait, wall_end)

    def wait_reason(self) -> str:
        """Why the world may not advance now ('' when it may)."""
        now = self.sim_time
        barrier = self.tracker.barriers.blocking(now, self.acked)
        if barrier is not None:
            if self._peer_alive('barrier'):
                return 'barrier'
            self.tracker.barriers.times.pop(0)
        if self.tracker.lockstep and self.acked < self.last_joint_stamp - 1e-9:
            _, q, qd = self.cell.joint_states()
            # While a goal runs the arm node acts on every joint state before the world goes on
            # (in every time mode), so what it does (a touch-down release, a failure, a hold)
            # happens at the same instant whatever the machine's load.
            if (self.tracker.active(now, q, qd) or self.arm_goal_running) and \
                    self._peer_alive('lockstep'):
                return 'lockstep'
        if self.awaiting_outcome is not None:
            if self.awaiting_outcome not in self.done and self._peer_alive('outcome'):
                return 'outcome'
            self.awaiting_outcome = None
        if self.goal_pending is not None:
            if self.goal_pending == self.station_box and self._peer_alive('goal'):
                return 'goal'
            self.goal_pending = None
        if self.mode.kind != 'sync':
            return ''
        if self.awaiting_feed and self._peer_alive('feed'):
            return 'feed'
        _, q, qd = self.cell.joint_states()
        # The decision image waits for decision_delay after the latest outcome (and a
        # container change for its end): time must run.
        image_due = (self.station_box is not None and self.decision_for != self.station_box
                     or self._final_image_due()) and \
            now < max(self.last_outcome_time + self.params.decision_delay,
                      self.changing_until)
        if not (image_due or world_moving(self.cell.belt_moving(), bool(self.settling),
                                          self.tracker.active(now, q, qd))):
            return 'graph'   # a decision, a goal or a spawn: nothing moves until one comes
        return ''

    def _peer_alive(self, why: str) -> bool:
        """Watchdog of a wait on another node: after lockstep_timeout wall seconds it is given
        up with a warning (the peer may be gone), so the cell never hangs."""
        if self.waiting != why or self.wait_since is None:
            return True
        if time.monotonic() - self.wait_since < self.params.lockstep_timeout:
            return True
        peer = {'barrier': 'the arm node at a barrier', 'lockstep': 'the arm node',
                'feed': 'the conveyor', 'outcome': f'the outcome of {self.awaiting_outcome}',
                'goal': 'the trajectory of the goal for ' + str(self.goal_pending)}[why]
        self.log.warning(f'waited {self.params.lockstep_timeout:g} s (wall) for {peer} at '
                         f't={self.sim_time:.3f} s; going on')
        if why == 'feed':
            self.awaiting_feed = False
        if why == 'goal':
            self.goal_pending = None
        if why == 'outcome':
            self.awaiting_outcome = None
        if why == 'lockstep':
            self.arm_goal_running = False   # its goal is gone with it; the next ack says anew
        self.wait_since = time.monotonic()
        return False

    def _after_step(self, target) -> None:
        """What happens at simulated times: publications, the station, settling, images."""
        now = self.sim_time
        self._record_contacts()
        box = self.station_box
        if box is not None and self.station_pose is None and \
                self.cell.at_pick_station() == box:
            # The step it arrived at the station: its pose then is its pick pose.
            _, pos, quat = self.cell.box_poses([box], conveyor=True)
            self.station_pose = (pos[0], quat[0])
        if self.tracker.barriers.blocking(now, self.acked) is not None:
            self._publish_joints()   # the state at the barrier: the arm node acts on it
        for key, hz in self.rates.items():
            if hz > 0 and now >= self._sim_due[key] - 1e-9:
                self._sim_due[key] = max(self._sim_due[key] + 1.0 / hz, now)
                if key == 'clock':
                    self.out.clock()
                elif key == 'parcels':
                    self.out.parcels()
                elif key == 'depth':
                    self._request_periodic_depth()
                else:
                    self._publish_joints()
                    self._step_faults()
                    if target is not None:
                        self._track_error(target[0])
                    self._check_station()
                    self._check_settling()
                    self._maybe_decision_image()

    def _publish_joints(self) -> None:
        if self.joints_silent():
            return
        self.out.joints()
        self.last_joint_stamp = self.sim_time

    def _waiting(self, why: str, wall: float) -> None:
        """Bookkeeping of the world's waits; while it waits, the clock, the joint states and
        the parcels are re-published (and the decision image now and then)."""
        if why != self.waiting:
            if self.waiting and self.wait_since is not None:
                self.hold_wall[self.waiting] = self.hold_wall.get(self.waiting, 0.0) + \
                    wall - self.wait_since
            self.waiting, self.wait_since = why, (wall if why else None)
            # A barrier or lockstep wait stands at the joint state just published; one more at
            # its start would go out at an instant the wall clock chose (how the steps fell
            # into ticks), and the arm node acts on every state.
            if why and why not in ('barrier', 'lockstep'):
                self.out.clock()
                self._publish_joints()
                self.out.parcels()
                self._maybe_decision_image()
            self.pacer.anchor(self.sim_time, wall)
        if not why:
            return
        self.pacer.anchor(self.sim_time, wall)
        if wall >= self._hold_due:
            self._hold_due = wall + HOLD_REPUBLISH
            self.out.clock()
            self._publish_joints()
            self.out.parcels()
        self.out.hold(wall)

    # -- depth images ------------------------------------------------------------------------

    def _request(self, decision: bool) -> None:
        now = self.sim_time
        self.renderer.request(now, int(round(now * 1e9)), decision=decision)

    def _final_image_due(self) -> bool:
        """The feed has ended and the container has not been seen since the last outcome."""
        return not self.feed_open and self.station_box is None and \
            self.final_for != self.last_outcome_time > -math.inf

    def _view_clear(self) -> bool:
        """Nothing settles, the arm stands still, the latest outcome (and container change)
        is old enough for a decision image."""
        now = self.sim_time
        _, q, qd = self.cell.joint_states()
        return not (self.settling or self.tracker.active(now, q, qd)
                    or now < self.last_outcome_time + self.params.decision_delay
                    or now < self.changing_until)

    def _maybe_final_image(self) -> None:
        """One image of the container at the end of the feed (the record's last observation),
        once everything has settled and the arm is out of view."""
        if not self._final_image_due() or not self._view_clear() or \
                any(self.cell.arm_in_view(k) for k in range(len(self.cell.containers))):
            return
        self.final_for = self.last_outcome_time
        self.out.decision_images_gone()
        # Re-sent while the world waits, as a decision image is (the record's last view).
        self._request(decision=True)

    def _maybe_decision_image(self) -> None:
        """Render the image the agent decides from, once per parcel: the parcel waits at the
        pick station, the arm stands still out of every camera's view, nothing settles, and
        the latest outcome is decision_delay old."""
        box = self.station_box
        if box is None:
            self._maybe_final_image()
            return
        if box == self.decision_for or self.cell.at_pick_station() != box or \
                not self._view_clear():
            return
        in_view = [k for k in range(len(self.cell.containers)) if self.cell.arm_in_view(k)]
        if in_view:
            # At rest in view: it stopped there (a failed goal holds the arm where it is) and
            # will not leave before the next goal, which needs this image.
            self.decision_images_with_arm += 1
            self.log.warning(f'the arm stands still in the view of camera(s) {in_view}; the '
                             f'decision image for {box} shows it')
        self.decision_for = box
        self.out.decision_images_gone()
        self.trace.record(self.sim_time, 'decision_image', box=box)
        self._request(decision=True)

    def _request_periodic_depth(self) -> None:
        """A periodic image (depth_rate): skipped while the renderer is busy, and while the arm
        or a held parcel is in a camera's view (as a triggered capture would be), so no image
        the agent can take shows them over the container."""
        if self.renderer.busy():
            self.depth_skipped += 1
            return
        if any(self.cell.arm_in_view(k) for k in range(len(self.cell.containers))):
            self.depth_arm_in_view += 1
            return
        self._request(decision=False)

    def poll_images(self) -> tuple[float, list[np.ndarray], bool] | None:
        """(stamp s, [depth per container], decision) of a finished render, faults applied."""
        done = self.renderer.poll()
        if done is None:
            return None
        stamp, images, decision = done
        key = int(round(stamp * 1e9))
        return stamp, [self._corrupt(d, key + k) for k, d in enumerate(images)], decision

    # -- tracking ----------------------------------------------------------------------------

    def _track_error(self, target: np.ndarray) -> None:
        """Largest joint error of the trajectory in progress, logged when it ends."""
        _, actual, _ = self.cell.joint_states()
        err = float(np.abs(actual - target).max())
        tracker = self.tracker
        tracker.max_error = max(tracker.max_error, err)
        if tracker.max_error > 0.1 and not tracker.warned:
            tracker.warned = True
            self.log.warning(
                f'arm lags its trajectory by {err:.2f} rad (joints '
                f'{np.round(actual, 2).tolist()}, target {np.round(target, 2).tolist()}); '
                f'contacts: {self._arm_contacts()}')
        if tracker.t is not None and len(tracker.t) > 1 and self.sim_time > tracker.t[-1] \
                and not tracker.reported:
            tracker.reported = True
            self.log.info(f'trajectory done: largest tracking error {tracker.max_error:.3f} '
                          f'rad')

    def _record_contacts(self) -> None:
        """Each contact of an arm link with a container, a parcel in a container, the
        conveyor or the pedestal, counted once when it begins, against the box being handled
        (the one held, else the one whose trajectory runs)."""
        touching = self.cell.arm_contacts()
        new = touching - self.touching
        self.touching = touching
        if not new:
            return
        box = self.cell.held or self.trajectory_box or ''
        self.arm_contact_log.setdefault(box, []).extend(sorted(new))
        self.arm_contacts_total += len(new)
        self.log.warning(f'arm contact while handling {box or "no parcel"}: ' + ', '.join(
            f'{link} -> {what}' for link, what in sorted(new)))

    def _arm_contacts(self) -> list[str]:
        names = {r.body: i for i, r in self.cell.parcels.items()}
        names.update({b: i for i, (_, b) in self.cell.on_conveyor.items()})
        names.update({b: 'container' for b in self.cell.container_bodies})
        names[self.cell.conveyor.belt] = 'conveyor'
        # And what the held parcel touches: with ghost links it is what can stop the arm.
        return self.cell.arm.contacts(names) + self.cell.held_contacts(names)

    def load_trajectory(self, path: JointPath) -> str:
        """A trajectory on the UR driver's topic: '' when the arm follows it, else why it was
        refused (logged)."""
        _, q, _ = self.cell.joint_states()
        now = self.sim_time
        why = self.tracker.load(path, now, q)
        self.trace.record(now, 'trajectory', points=len(path.times), refused=why,
                          start=self.tracker.start if not why else None,
                          late=self.tracker.late if not why else None,
                          positions=trajectory_digest(path.names, path.positions))
        if why:
            self.log.error(f'trajectory refused: {why}')
            return why
        self.goal_pending = None
        self.trajectory_box = self.station_box   # its placement may come after it
        if self.faults['joint_silent'] > 0 and self.faults['joint_silent_at'] is None:
            self.faults['joint_silent_at'] = self.tracker.start + 1.0
        if self.tracker.late > 0:
            self.log.info(f'trajectory arrived {self.tracker.late * 1e3:.0f} ms (simulated) '
                          f'after its stamp; started on arrival')
        acknowledged = self.lockstep_connected()
        self.tracker.lockstep = acknowledged
        if not acknowledged:
            self.tracker.barriers = Barriers()   # nobody acknowledges: no barriers
        return ''

    def acknowledged(self, stamp: float, box_id: str, goal_ended: bool,
                     goal_succeeded: bool) -> bool:
        """The arm node acted on the joint state stamped `stamp` (and says whether its goal
        for box_id ended there, and how). True: step on at once (the arm node waits for the
        next state)."""
        self.acked = max(self.acked, stamp)
        # A goal runs on the arm node until it says it ended: sync mode keeps in lockstep with
        # it that long, also while the arm settles after its trajectory.
        self.arm_goal_running = bool(box_id) and not goal_ended
        if goal_ended:
            self.trace.record(self.sim_time, 'goal_ended', box=box_id,
                              succeeded=bool(goal_succeeded), on_state=stamp)
        if goal_ended and not goal_succeeded and box_id in self.known and \
                box_id not in self.done:
            # The box's outcome (the agent's rejection) follows through the agent; until it
            # comes the world stands at the state the goal failed on, in every run.
            self.awaiting_outcome = box_id
        return self.waiting in ('barrier', 'lockstep')

    # -- parcels -----------------------------------------------------------------------------

    def spawn(self, box_id: str, size: tuple[float, float, float],
              mass: float) -> tuple[str, str]:
        """A parcel onto the belt: ('accepted' | 'busy' | 'invalid', reason)."""
        status, reason = self._spawn(box_id, size, mass)
        self.trace.record(self.sim_time, 'spawn', box=box_id,
                          status={'accepted': 0, 'invalid': 1, 'busy': 2}[status])
        return status, reason

    def _spawn(self, box_id: str, size: tuple[float, float, float],
               mass: float) -> tuple[str, str]:
        self.awaiting_feed = False
        if box_id and box_id in self.known and box_id not in self.done:
            # A repeated request for a parcel still in the cell (its first answer was lost, or
            # a restarted conveyor asks again): the same parcel, already accepted.
            return 'accepted', ''
        reason = check_box(box_id, size, mass, self.container_size, self.known)
        if reason:
            name = box_id or f'invalid-{self.arrived}'
            if name in self.known:
                # Another parcel under an id already in the episode: it is recorded under a
                # name of its own, so every parcel keeps exactly one outcome.
                n = 2
                while f'{name}#{n}' in self.known:
                    n += 1
                name = f'{name}#{n}'
            self.known.add(name)
            self.arrived += 1
            self._outcome(name, 'rejected_invalid', reason)
            return 'invalid', reason
        if self.station_box is not None:
            return 'busy', f'station busy: {self.station_box} waits to be picked'
        from bpp_sim.physics.parcels import ParcelSpec

        self.known.add(box_id)
        self.arrived += 1
        self.cell.spawn_at_pick(ParcelSpec.from_size(box_id, size, mass or None), ride=True)
        self.station_box = box_id
        self.station_pose = None
        return 'accepted', ''

    def planned_placement(self, box_id: str, plan: Plan, decided_from: float) -> None:
        """The agent's plan for a box (its Placement), decided from images stamped then."""
        self.trace.record(self.sim_time, 'placement', box=box_id, container=int(plan.container),
                          at=[float(v) for v in plan.centre], decided_from=decided_from)
        self.planned[box_id] = plan
        if box_id == self.station_box and box_id != self.trajectory_box:
            # Its goal is on the way to the arm: the world waits for the trajectory, so it
            # starts where the arm node believes (every time mode; sync waits anyway).
            self.goal_pending = box_id

    def rejected(self, box_id: str, status: str, reason: str) -> None:
        """The agent will not place this box: take it out of the cell and account for it."""
        self.trace.record(self.sim_time, 'rejected', box=box_id,
                          status=STATUSES.index(status) if status in STATUSES else -1)
        if box_id in self.done or not (box_id in self.cell.parcels
                                       or box_id in self.cell.on_conveyor):
            return
        self.settling.pop(box_id, None)
        self.cell.remove_parcel(box_id)
        if self.station_box == box_id:
            self.station_box = None
            self.out.decision_images_gone()
        if status not in STATUSES:
            status = 'arm_failed'
        self._outcome(box_id, status, reason or 'rejected by the agent')

    def _check_station(self) -> None:
        box = self.station_box
        if box is not None and self.cell.held == box:
            self.station_box = None
            self.out.decision_images_gone()   # the view it was decided from is gone

    def suction(self, on: bool) -> tuple[bool, str]:
        """Switch the cup: (success, message)."""
        cup, _ = self.cell.arm.tcp_pose()
        self.log.info(f'suction {"on" if on else "off"} with the cup at '
                      f'{np.round(cup, 3).tolist()} (world)')
        self.trace.record(self.sim_time, 'suction', on=bool(on))
        if on:
            box_id = self.cell.set_suction(True)
            return box_id is not None, (f'holding {box_id}' if box_id else
                                        'no box top at the cup')
        released = self.cell.set_suction(False)
        if released is not None:
            self._released(released)
        return True, f'released {released or "nothing"}'

    def _released(self, box_id: str) -> None:
        """A box let go: it belongs to its planned container (or where it is) and settles."""
        plan = self.planned.get(box_id)
        _, pos, quat = self.cell.box_poses([box_id])
        if plan is not None and 0 <= plan.container < len(self.cell.containers):
            container = int(plan.container)
            centre, planned_quat = plan.centre, plan.quat
        else:
            container = self._container_under(pos[0])
            centre = self.cell.containers[container].to_container(pos[0])
            planned_quat = self.cell.containers[container].quat_to_container(quat[0])
        if box_id in self.cell.on_conveyor:
            self.cell.file_parcel(box_id, container, centre, planned_quat)
        else:  # picked again from where it lay: it belongs where it is let go now
            rec = self.cell.parcels[box_id]
            rec.container, rec.planned_centre, rec.planned_quat = container, centre, planned_quat
            geom = self.cell.containers[container]
            rec.released_centre = geom.to_container(pos[0])
            rec.released_quat = geom.quat_to_container(quat[0])
        self.settling[box_id] = self.sim_time
        push = self.faults['release_push']
        if push:
            self.cell.push(box_id, (push, 0.0, 0.0))
            self.log.warning(f'fault: {box_id} pushed at {push:g} m/s on release')
            self.faults['release_push'] = 0.0

    def _container_under(self, point_world: np.ndarray) -> int:
        for k, geom in enumerate(self.cell.containers):
            if geom.inside(geom.to_container(point_world)[None])[0]:
                return k
        return 0

    def _check_settling(self) -> None:
        if not self.settling:
            return
        now = self.sim_time
        ids = list(self.settling)
        at_rest = self.cell.resting(ids)
        outcomes = None
        for n, box_id in enumerate(ids):
            age = now - self.settling[box_id]
            resting = bool(at_rest[n])
            if not (age > 0.15 and resting) and age < self.params.settle_timeout:
                continue
            outcomes = outcomes or self.cell.outcomes()
            o = outcomes[box_id]
            del self.settling[box_id]
            reason = '' if o['status'] == 'placed' else (
                f'{o["status"]} after release: tilt {math.degrees(o["tilt"]):.0f} deg, '
                f'{o["displacement"] * 100:.1f} cm from the plan')
            if not resting:
                reason = (reason + '; ' if reason else '') + \
                    f'still moving after {self.params.settle_timeout:.1f} s'
            if o['status'] == 'fallen':
                self.cell.parcels[box_id].container = -1
            self._outcome(box_id, PHYSICS_STATUS[o['status']], reason, o['container'], o)

    def _outcome(self, box_id: str, status: str, reason: str = '', container: int = 0,
                 settled: dict | None = None) -> None:
        if box_id in self.done:
            return
        self.done.add(box_id)
        self.counts[status] += 1
        contacts = self.arm_contact_log.get(box_id, [])
        if contacts:
            pairs = sorted(set(contacts))
            reason = (reason + '; ' if reason else '') + f'arm contacts {len(contacts)}: ' + \
                ', '.join(f'{link} -> {what}' for link, what in pairs)
        self.trace.record(self.sim_time, 'outcome', box=box_id, status=status)
        self.last_outcome_time = self.sim_time
        # Sync: the conveyor feeds the next box in answer to this outcome; the world waits for
        # it, so the next box starts its ride at the same simulated instant in every run.
        self.awaiting_feed = self.mode.kind == 'sync' and self.feed_open and \
            self.feed_connected()
        text = f'{box_id}: {status}' + (f' ({reason})' if reason else '')
        # Two calls: rclpy's logger refuses one call site at two severities.
        if status == 'placed':
            self.log.info(text)
        else:
            self.log.warning(text)
        self.out.outcome(Outcome(box_id, status, reason, max(container, 0), self.sim_time,
                                 self.planned.get(box_id), settled))
        self.out.state()

    def feed(self, boxes_queued: bool) -> None:
        """The conveyor's queue: whether boxes are still to come."""
        self.feed_open = boxes_queued
        if not self.feed_open:
            self.awaiting_feed = False

    # -- container changes -------------------------------------------------------------------

    def change_container(self, slot: int) -> tuple[bool, str, dict | None]:
        """Close the container in `slot` (it leaves with its parcels) and put an empty one in
        its place, ready change_duration simulated seconds from now: (success, message, the
        change: slot, closed_id, boxes, utilization, new_id, ready_at). Refused while the arm
        holds a parcel for it, a parcel in it still settles, or a change is under way."""
        now = self.sim_time
        why = self._change_refused(slot, now)
        self.trace.record(now, 'change_container', slot=int(slot), refused=why)
        if why:
            self.log.warning(f'container change refused: {why}')
            return False, why, None
        state = self.container_states()[slot]
        gone = [i for i, rec in self.cell.parcels.items() if rec.container == slot]
        for box_id in gone:
            self.cell.remove_parcel(box_id)
        change = {'slot': int(slot), 'closed_id': self.slot_ids[slot],
                  'boxes': state['boxes_placed'], 'utilization': state['utilization'],
                  'new_id': self.next_container_id,
                  'ready_at': now + self.params.change_duration}
        self.closed.append(change)
        self.slot_ids[slot] = change['new_id']
        self.next_container_id += 1
        self.changing_until = change['ready_at']
        # The image the waiting parcel was to be decided from shows the full container.
        self.decision_for = None
        self.out.decision_images_gone()
        self.out.state()
        message = (f'container {change["closed_id"]} in slot {slot} closed with '
                   f'{change["boxes"]} parcel(s) at utilization {change["utilization"]:.3f}; '
                   f'container {change["new_id"]} ready at t={change["ready_at"]:.2f} s')
        self.log.info(message)
        return True, message, change

    def _change_refused(self, slot: int, now: float) -> str:
        """Why the container in `slot` cannot be changed now ('' when it can)."""
        if not 0 <= slot < len(self.cell.containers):
            return f'container slot {slot} does not exist (the cell has ' \
                f'{len(self.cell.containers)})'
        if now < self.changing_until:
            return f'a container change runs until t={self.changing_until:.2f} s'
        held = self.cell.held
        plan = self.planned.get(held) if held is not None else None
        if held is not None and (plan is None or plan.container == slot):
            return f'the arm holds {held} for container slot {slot}'
        if self.cell.arm_in_view(slot):
            return f'the arm is over container slot {slot}'
        settling = [i for i in self.settling if self.cell.parcels[i].container == slot]
        if settling:
            return f'{", ".join(sorted(settling))} still settle(s) in container slot {slot}'
        return ''

    # -- what the node publishes -------------------------------------------------------------

    def parcel_states(self) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
        """(box id, state, position, quaternion xyzw) of every parcel in the world; state is
        grasped | at_pick_station | on_conveyor | fallen | in_container."""
        ids, pos, quat = self.cell.box_poses(conveyor=True)
        station = self.cell.at_pick_station()
        states = []
        for i, box_id in enumerate(ids):
            if self.cell.held == box_id:
                state = 'grasped'
            elif box_id in self.cell.on_conveyor:
                state = 'at_pick_station' if station == box_id else 'on_conveyor'
            else:
                state = 'fallen' if self.cell.parcels[box_id].container < 0 else 'in_container'
            p, q = pos[i], quat[i]
            if state == 'at_pick_station' and box_id == self.station_box and \
                    self.station_pose is not None:
                # The pose it arrived with, in every message while it waits: the pick pose is
                # then the same whichever of these messages (best effort) the conveyor reads
                # first, though the parcel jiggles on the belt by micrometres.
                p, q = self.station_pose
            states.append((box_id, state, p, q))
        return states

    def container_states(self) -> list[dict]:
        """Per container slot: its id, the boxes placed in it and its utilization."""
        states = []
        parcels = self.cell.parcels
        for k, geom in enumerate(self.cell.containers):
            inside = [i for i in self.done if i in parcels and parcels[i].container == k]
            volume = geom.length * geom.width * geom.height
            states.append({'slot': k, 'container': self.slot_ids[k],
                           'boxes_placed': len(inside),
                           'utilization': self.cell.inside_volume(k) / volume if inside
                           else 0.0})
        return states

    def diagnostics(self) -> dict[str, str]:
        """The time mode and the real-time factors achieved (for /diagnostics)."""
        sim, _ = self.rtf_total
        wall = time.monotonic() - self.first_wall
        return {'time_mode': str(self.mode), 'sim_time': f'{self.sim_time:.3f}',
                'sim_s': f'{sim:.3f}', 'wall_s': f'{wall:.3f}',
                'realtime_factor': f'{sim / max(wall, 1e-9):.3f}',
                'arm_moving_sim_s': f'{self.rtf_moving[0]:.3f}',
                'arm_moving_wall_s': f'{self.rtf_moving[1]:.3f}',
                'realtime_factor_arm_moving':
                    f'{self.rtf_moving[0] / max(self.rtf_moving[1], 1e-9):.3f}',
                'step_cpu_s': f'{self.step_cpu:.3f}', 'waiting': self.waiting or 'no',
                'decision_images_with_arm': str(self.decision_images_with_arm),
                'arm_contacts': str(self.arm_contacts_total),
                **{f'wait_wall_s_{k}': f'{v:.3f}' for k, v in self.hold_wall.items()}}

    def report(self) -> str:
        sim, wall = self.rtf_total
        moving_sim, moving_wall = self.rtf_moving
        return (f'time mode {self.mode}: sim {sim:.1f} s stepped in {wall:.1f} s wall '
                f'(real time factor {sim / max(wall, 1e-9):.2f}; while the arm moves '
                f'{moving_sim / max(moving_wall, 1e-9):.2f}); stepping used {self.step_cpu:.1f} '
                f's CPU ({sim / max(self.step_cpu, 1e-9):.1f}x real time capacity); waits '
                f'(wall s) { {k: round(v, 1) for k, v in self.hold_wall.items()} }; depth '
                f'images skipped (renderer busy): {self.depth_skipped}')

    # -- episodes ----------------------------------------------------------------------------

    def reset(self, seed: int = 0) -> str:
        """A new episode in a new world (seed 0: the configured one); what was cleared."""
        self.trace.record(self.sim_time, 'reset', seed=int(seed))
        pending = [i for i in self.known if i not in self.done]
        self.renderer.close()
        self.cell.close()
        self._build_cell(int(seed) or self.params.seed)
        self._start_clock()
        self.out.state()
        return (f'cell reset; {len(pending)} box(es) without an outcome were cleared: '
                f'{", ".join(sorted(pending))}' if pending else 'cell reset')
