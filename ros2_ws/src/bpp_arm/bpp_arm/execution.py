"""Following a pick-and-place plan as it executes: progress, phase, suction events, failures.

The real driver's scaled_joint_trajectory_controller advances trajectory time by the speed
scaling (percent); the tracker advances its own trajectory clock the same way from the wall
clock and the latest published scaling, and compares the measured joints (by name) with the
plan at the time they were measured: a joint state that arrives late (transport, a busy
executor) is compared with where the plan was at its stamp, not where it is on arrival. No ROS
here: the arm node feeds it and acts on what it reports.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from bpp_arm.kinematics import forward
from bpp_arm.planning import PickPlacePlan
from bpp_arm.timing import MotionLimits


@dataclass
class TrackerStatus:
    phase: str
    progress: float
    tracking_error: float
    # Suction command due now: True (on), False (off) or None.
    suction: bool | None
    done: bool
    failure: str
    # The held parcel touched down before its planned place: the tracking error in the
    # descend exceeded contact_tolerance (release it there; see ExecutionTracker).
    contact: bool = False


# Joint states older than this (s), or stamped this far in the future, are on another clock
# (e.g. simulated time against wall time, 1e9 s apart): their age is not used. Above the arm
# node's joint_state_timeout (3 s), so a message that is late but on the same clock is still
# compared at its stamp: a starved executor held joint states back 1.2 s in the in-process
# node test, and taking those against the plan *now* read as a 1-1.5 rad tracking error.
MAX_MEASUREMENT_AGE = 5.0


class ExecutionTracker:
    """Feed `update` with the wall-clock step, the speed scaling (fraction), the measured joint
    positions in the plan's joint order and how long ago they were measured (now minus the
    message's stamp); it reports what to do."""

    def __init__(self, plan: PickPlacePlan, tracking_tolerance: float = 0.2,
                 settle_tolerance: float = 0.02, timeout: float | None = None,
                 limits: MotionLimits | None = None, velocity_margin: float = 1.2,
                 lag_window: float = 0.2, contact_tolerance: float = 0.0,
                 touchdown_window: float = math.inf) -> None:
        """contact_tolerance (rad, 0: off): in the descend, with the parcel held, a tracking
        error above it is read as the parcel touching down early (on a neighbour's edge, a
        higher surface than observed) and reported as contact, not failure: a force-guarded
        place stops there and lets go, where a rigid one would push on until it fails.

        touchdown_window (m): a touch-down counts only with the measured TCP at most this high
        above the planned place. Higher up, the lag is the held parcel brushing a wall or a
        neighbour's side on its way down, not a surface under it; letting go there drops the
        parcel from that height, so the arm goes on (and fails past tracking_tolerance)."""
        if tracking_tolerance <= 0 or settle_tolerance <= 0:
            raise ValueError('tolerances must be > 0 rad')
        if not 0 <= contact_tolerance < tracking_tolerance:
            raise ValueError(f'contact_tolerance must be >= 0 and below the tracking '
                             f'tolerance {tracking_tolerance} rad, got {contact_tolerance}')
        if not touchdown_window > 0:
            raise ValueError(f'touchdown_window must be > 0 m, got {touchdown_window}')
        self.contact_tolerance = contact_tolerance
        self.touchdown_window = touchdown_window
        # The arm followed the plan in this descend (within the contact tolerance) at least
        # once: a lag after that is a touch-down, one from the first look in it a failure.
        self._tracked_descend = False
        self.plan = plan
        self._place_tcp_z = self._tcp_z(plan.waypoints['place']) \
            if 'place' in plan.waypoints else None
        self.limits = limits or MotionLimits.for_robot(plan.robot)
        # Measured velocities are noisy: a breach is beyond the limit by this factor.
        self.velocity_margin = velocity_margin
        # Without a measurement age (no stamp) the error is taken against the nearest plan
        # point within this much trajectory time before now (s): joint states arrive late.
        self.lag_window = max(0.0, lag_window)
        self.tracking_tolerance = tracking_tolerance
        self.settle_tolerance = settle_tolerance
        # Wall-clock budget: twice the plan at full speed plus 5 s unless given.
        self.timeout = 2.0 * plan.duration + 5.0 if timeout is None else timeout
        self.trajectory_time = 0.0
        self.wall_time = 0.0
        self.max_error = 0.0
        self._suction_on_sent = False
        self._suction_off_sent = False
        # (wall time, trajectory time) of the recent updates: the trajectory time at a stamp.
        self._history_wall = [0.0]
        self._history_trajectory = [0.0]

    def _tcp_z(self, q: np.ndarray) -> float:
        """Height of the TCP (tcp_offset along the tool's z from tool0) in the base frame."""
        pose = forward(np.asarray(q, float), self.plan.robot)
        return float(pose[2, 3] + self.plan.tcp_offset * pose[2, 2])

    def height_above_place(self, q: np.ndarray) -> float:
        """How far the TCP at joints q stands above the planned place (m; inf: unknown)."""
        if self._place_tcp_z is None:
            return math.inf
        return self._tcp_z(q) - self._place_tcp_z

    def trajectory_time_at(self, age: float) -> float:
        """Trajectory time `age` seconds (wall clock) before the latest update."""
        if age <= 0.0:   # measured now (a simulator stepping with the plan): no search
            return self.trajectory_time
        return float(np.interp(self.wall_time - age, self._history_wall,
                               self._history_trajectory))

    def _error(self, measured: np.ndarray, age: float | None) -> float:
        """Largest joint error to the plan: at the measurement's time when its age is known,
        else at the best-matching time in the lag window."""
        if age is not None:
            ref = self.plan.trajectory.positions_at(np.array([self.trajectory_time_at(age)]))
            return float(np.max(np.abs(ref[0] - measured)))
        now = self.trajectory_time
        # Every 5 ms of the window: a lag between samples adds at most v * 2.5 ms.
        n = max(2, int(math.ceil(self.lag_window / 0.005)) + 1)
        refs = self.plan.trajectory.positions_at(
            np.linspace(max(0.0, now - self.lag_window), now, n))
        return float(np.min(np.max(np.abs(refs - measured), axis=1)))

    def update(self, wall_dt: float, speed_scaling: float, measured: np.ndarray,
               measured_velocity: np.ndarray | None = None,
               measured_age: float | None = None) -> TrackerStatus:
        """measured_age: seconds between the measurement and now (None: unknown, the lag
        window applies; an age beyond MAX_MEASUREMENT_AGE either way counts as unknown)."""
        plan = self.plan
        self.wall_time += max(0.0, wall_dt)
        scale = speed_scaling if math.isfinite(speed_scaling) else 1.0
        self.trajectory_time = min(plan.duration,
                                   self.trajectory_time + max(0.0, wall_dt) * max(0.0, scale))
        self._history_wall.append(self.wall_time)
        self._history_trajectory.append(self.trajectory_time)
        if len(self._history_wall) > 8 and \
                self._history_wall[1] < self.wall_time - 2 * MAX_MEASUREMENT_AGE:
            del self._history_wall[0], self._history_trajectory[0]
        age = measured_age
        if age is not None and not (math.isfinite(age) and
                                    -0.05 <= age <= MAX_MEASUREMENT_AGE):
            age = None
        error = self._error(np.asarray(measured, float),
                            None if age is None else max(0.0, age))
        self.max_error = max(self.max_error, error)
        suction = None
        if not self._suction_on_sent and self.trajectory_time >= plan.suction_on_time:
            self._suction_on_sent, suction = True, True
        elif not self._suction_off_sent and self.trajectory_time >= plan.suction_off_time:
            self._suction_off_sent, suction = True, False
        finished = self.trajectory_time >= plan.duration
        failure = ''
        q = np.asarray(measured, float)
        outside = (q < self.limits.position_lower) | (q > self.limits.position_upper)
        too_fast = np.zeros(6, bool) if measured_velocity is None else (
            np.abs(np.asarray(measured_velocity, float))
            > self.limits.velocity * self.velocity_margin)
        names = plan.trajectory.joint_names
        phase = plan.phase_at(self.trajectory_time)
        # A touch-down: the arm followed the plan in the descend (within the contact
        # tolerance) and lags now, near the place. An arm that comes into the descend already
        # lagging (stuck earlier, seen late by a starved loop) has failed.
        lagging = error > self.contact_tolerance
        contact = bool(self.contact_tolerance > 0 and phase == 'descend'
                       and self._tracked_descend and lagging
                       and self._suction_on_sent and not self._suction_off_sent
                       and not outside.any()
                       and (math.isinf(self.touchdown_window)
                            or self.height_above_place(q) <= self.touchdown_window))
        if phase == 'descend' and not lagging:
            self._tracked_descend = True
        if contact:
            pass   # the caller releases and retreats; the plan ends here
        elif outside.any() or too_fast.any():
            which = [names[j] for j in np.flatnonzero(outside | too_fast)]
            failure = (f'joint limit breached ({"position" if outside.any() else "velocity"}) '
                       f'by {", ".join(which)} at t={self.trajectory_time:.2f} s')
        elif error > self.tracking_tolerance:
            failure = (f'tracking error {error:.3f} rad exceeds {self.tracking_tolerance} rad '
                       f'in phase {plan.phase_at(self.trajectory_time)} '
                       f'at t={self.trajectory_time:.2f} s')
        elif self.wall_time > self.timeout:
            failure = (f'timeout: {self.wall_time:.1f} s elapsed (budget {self.timeout:.1f} s), '
                       f'trajectory at {self.trajectory_time:.2f} of {plan.duration:.2f} s')
        done = finished and error <= self.settle_tolerance and not failure
        progress = self.trajectory_time / plan.duration if plan.duration > 0 else 1.0
        return TrackerStatus('done' if done else phase, float(progress), error, suction, done,
                             failure, contact)


@dataclass(frozen=True)
class ExecutionSettings:
    """How a plan is followed: the arm node's parameters of the same names, and their
    defaults; the physics env's arm mode follows its plans with the same ones."""
    tracking_tolerance: float = 0.2   # rad: beyond it the goal fails
    settle_tolerance: float = 0.02    # rad: within it at the end the goal is done
    lag_window: float = 0.2           # s
    # A force-guarded place, with the tracking error as the force: in the descend, with the
    # parcel held, an error above this (rad) is the parcel touching down early (a
    # neighbour's edge, a surface higher than observed); it is released there and the arm
    # retreats, where a rigid place would push on to a tracking-error failure. 0: off.
    contact_tolerance: float = 0.05
    touchdown_window: float = 0.05    # m: see ExecutionTracker

    def tracker(self, plan: PickPlacePlan, contact: bool = True,
                timeout: float | None = None,
                limits: MotionLimits | None = None) -> ExecutionTracker:
        """A tracker for plan; contact False: no touch-down (the parcel is gone)."""
        return ExecutionTracker(plan, self.tracking_tolerance, self.settle_tolerance, timeout,
                                limits, lag_window=self.lag_window,
                                contact_tolerance=self.contact_tolerance if contact else 0.0,
                                touchdown_window=self.touchdown_window)


def descend_time_at_height(plan: PickPlacePlan, height: float, samples: int = 400) -> float:
    """The first trajectory time in the plan's descend with the planned TCP at most `height`
    (m) above the place (tests stop the arm there); ValueError if it never comes that low."""
    tracker = ExecutionTracker(plan)
    start, end = next((s, e) for name, s, e in plan.phases if name == 'descend')
    for t in np.linspace(start, end, samples):
        if tracker.height_above_place(plan.trajectory.state_at(t)[0]) <= height:
            return float(t)
    raise ValueError(f'the descend never comes within {height} m of the place')
