"""ExecutionTracker: trajectory clock under speed scaling, suction events, failures."""

import numpy as np
import pytest

from bpp_arm.execution import descend_time_at_height, ExecutionTracker
from bpp_arm.layout import CellLayout
from bpp_arm.planning import PickPlaceConfig, plan_pick_and_place


@pytest.fixture(scope='module')
def plan():
    layout = CellLayout()
    return plan_pick_and_place([0.95, 0.0, 0.1], [-0.2, 0.6, -0.6], 0.0, box_height=0.2,
                               q_start=layout.ready_q(),
                               config=PickPlaceConfig(tcp_offset=layout.tcp_offset))


def follow(tracker, plan, dt, scale, lag=0.0):
    statuses = []
    for _ in range(int(3 * plan.duration / dt) + 10):
        t = min(plan.duration, tracker.trajectory_time + dt * scale - lag)
        q, _ = plan.trajectory.state_at(max(0.0, t))
        statuses.append(tracker.update(dt, scale, q))
        if statuses[-1].done or statuses[-1].failure:
            break
    return statuses


def test_perfect_tracking_finishes_with_both_suction_events(plan):
    tracker = ExecutionTracker(plan)
    statuses = follow(tracker, plan, 0.02, 1.0)
    assert statuses[-1].done and not statuses[-1].failure
    assert [s.suction for s in statuses if s.suction is not None] == [True, False]
    phases = [s.phase for s in statuses]
    assert phases.index('pick') < phases.index('release') < phases.index('done')
    assert tracker.max_error < 1e-9


def test_speed_scaling_slows_the_clock(plan):
    tracker = ExecutionTracker(plan)
    follow(tracker, plan, 0.02, 0.5)
    assert tracker.wall_time == pytest.approx(2 * plan.duration, abs=0.05)


def test_stuck_arm_is_a_tracking_failure(plan):
    tracker = ExecutionTracker(plan, tracking_tolerance=0.1)
    q0 = plan.trajectory.positions[0]
    status = None
    for _ in range(500):
        status = tracker.update(0.02, 1.0, q0)
        if status.failure:
            break
    assert 'tracking error' in status.failure and status.phase != 'done'


def test_timeout(plan):
    tracker = ExecutionTracker(plan, timeout=1.0)
    q0 = plan.trajectory.positions[0]
    status = None
    for _ in range(100):
        status = tracker.update(0.02, 0.0, q0)  # speed scaling 0: the arm is paused
        if status.failure:
            break
    assert status.failure.startswith('timeout')
    assert np.isclose(tracker.trajectory_time, 0.0)


def test_limit_breach_fails(plan):
    tracker = ExecutionTracker(plan)
    q = plan.trajectory.positions[0].copy()
    status = tracker.update(0.02, 1.0, q, measured_velocity=[0, 0, 0, 0, 0, 5.0])
    assert 'joint limit breached (velocity) by wrist_3_joint' in status.failure
    q[2] = 3.3  # elbow beyond pi
    status = ExecutionTracker(plan).update(0.02, 1.0, q)
    assert 'joint limit breached (position) by elbow_joint' in status.failure


def test_late_joint_states_within_the_lag_window_are_not_errors(plan):
    # The arm reported 60 ms late: inside the 0.2 s window the error is ~0, without it large.
    late = ExecutionTracker(plan, tracking_tolerance=0.05)
    strict = ExecutionTracker(plan, tracking_tolerance=10.0, lag_window=0.0)
    for tracker in (late, strict):
        for _ in range(int(plan.duration / 0.02)):
            tracker.update(0.02, 1.0, plan.trajectory.state_at(
                max(0.0, tracker.trajectory_time + 0.02 - 0.06))[0])
    assert late.max_error < 0.01
    assert strict.max_error > 0.05


def run_stamped(tracker, plan, scale, delay, arm_lag=0.0):
    """Joint states that take `delay` s (wall) to arrive, of an arm `arm_lag` s (trajectory
    time) behind its plan, each given with its age."""
    dt, measured = 0.02, []  # (wall time of the measurement, q)
    for _ in range(int(plan.duration / (dt * scale))):
        wall = tracker.wall_time + dt
        t = max(0.0, min(plan.duration, wall * scale) - arm_lag)
        measured.append((wall, plan.trajectory.state_at(t)[0]))
        arrived = [m for m in measured if m[0] <= wall - delay] or measured[:1]
        stamp, q = arrived[-1]
        tracker.update(dt, scale, q, measured_age=wall - stamp)


@pytest.mark.parametrize('scale', [1.0, 0.5])
def test_late_joint_states_are_compared_with_the_plan_at_their_stamp(plan, scale):
    # 80 ms late at every message: against the plan on arrival (no window) that is a large
    # error; at the stamp it is none.
    stamped = ExecutionTracker(plan, tracking_tolerance=10.0, lag_window=0.0)
    run_stamped(stamped, plan, scale, delay=0.08)
    assert stamped.max_error < 1e-6
    unstamped = ExecutionTracker(plan, tracking_tolerance=10.0, lag_window=0.0)
    for _ in range(int(plan.duration / (0.02 * scale))):
        t = max(0.0, unstamped.trajectory_time + 0.02 * scale - 0.08 * scale)
        unstamped.update(0.02, scale, plan.trajectory.state_at(t)[0])
    assert unstamped.max_error > 0.05


def test_joint_states_a_second_late_are_still_compared_at_their_stamp(plan):
    # A starved executor can hold joint states back over a second (measured 1.2 s in the
    # in-process node test); on the same clock they still match the plan at their stamp.
    stamped = ExecutionTracker(plan, tracking_tolerance=0.05, lag_window=0.0)
    run_stamped(stamped, plan, 1.0, delay=1.5)
    assert stamped.max_error < 1e-6


def test_a_lagging_arm_is_an_error_even_inside_the_lag_window(plan):
    # The lag window would hide a real 0.1 s lag of the arm; with stamps it shows.
    stamped = ExecutionTracker(plan, tracking_tolerance=10.0)
    run_stamped(stamped, plan, 1.0, delay=0.0, arm_lag=0.1)
    assert stamped.max_error > 0.05


def test_an_age_on_another_clock_falls_back_to_the_lag_window(plan):
    tracker = ExecutionTracker(plan, tracking_tolerance=0.05)
    for _ in range(int(plan.duration / 0.02)):
        q = plan.trajectory.state_at(max(0.0, tracker.trajectory_time + 0.02 - 0.06))[0]
        tracker.update(0.02, 1.0, q, measured_age=1.7e9)  # wall stamp against sim time
    assert tracker.max_error < 0.01


def _stuck_at(tracker, plan, t_stop, dt=0.02):
    """The arm follows the plan until t_stop, then stays there (a parcel that touched down)."""
    statuses = []
    while tracker.trajectory_time < plan.duration and len(statuses) < 10_000:
        q, _ = plan.trajectory.state_at(min(tracker.trajectory_time + dt, t_stop))
        statuses.append(tracker.update(dt, 1.0, q))
        if statuses[-1].failure or statuses[-1].contact or statuses[-1].done:
            break
    return statuses


def test_a_parcel_stopped_in_the_descend_is_a_touch_down_not_a_failure(plan):
    start, end = next((s, e) for name, s, e in plan.phases if name == 'descend')
    tracker = ExecutionTracker(plan, contact_tolerance=0.05)
    last = _stuck_at(tracker, plan, start + 0.5 * (end - start))[-1]
    assert last.contact and not last.failure and last.phase == 'descend'
    assert 0.05 < last.tracking_error < tracker.tracking_tolerance
    # Without the contact tolerance the same stop is the rigid place's tracking failure.
    rigid = _stuck_at(ExecutionTracker(plan), plan, start + 0.5 * (end - start))[-1]
    assert 'tracking error' in rigid.failure and 'descend' in rigid.failure


def test_a_stop_outside_the_descend_stays_a_failure_with_a_contact_tolerance(plan):
    start, end = next((s, e) for name, s, e in plan.phases if name == 'transfer')
    last = _stuck_at(ExecutionTracker(plan, contact_tolerance=0.05), plan,
                     0.5 * (start + end))[-1]
    assert not last.contact and 'tracking error' in last.failure


def _held_back(tracker, plan, where, dt=0.02, until=None):
    """Joint states measured now (age 0) of an arm at where(trajectory time) as its clock runs;
    the statuses until a contact, a failure, or the trajectory time `until`."""
    statuses = []
    while not statuses or not (statuses[-1].contact or statuses[-1].failure):
        if until is not None and tracker.trajectory_time >= until:
            break
        q, _ = plan.trajectory.state_at(where(tracker.trajectory_time + dt))
        statuses.append(tracker.update(dt, 1.0, q, measured_age=0.0))
    return statuses


def test_a_stop_high_in_the_descend_is_a_brush_not_a_touch_down(plan):
    """Above the touch-down window the lag is the parcel brushing a side: no release there
    (it would drop the parcel from that height); held against it, the arm fails."""
    tracker = ExecutionTracker(plan, contact_tolerance=0.05, touchdown_window=0.05)
    assert tracker.height_above_place(plan.waypoints['place']) == pytest.approx(0.0, abs=1e-6)
    high = descend_time_at_height(plan, 0.3)
    statuses = _held_back(tracker, plan, lambda t: min(t, high))
    assert not any(s.contact for s in statuses)
    assert 'tracking error' in statuses[-1].failure and 'descend' in statuses[-1].failure


def test_a_stop_inside_the_touch_down_window_is_a_touch_down(plan):
    tracker = ExecutionTracker(plan, contact_tolerance=0.05, touchdown_window=0.05)
    low = descend_time_at_height(plan, 0.04)
    last = _held_back(tracker, plan, lambda t: min(t, low))[-1]
    assert last.contact and not last.failure and last.phase == 'descend'


def test_a_brush_high_up_then_a_touch_down_low_is_still_a_touch_down(plan):
    """The parcel lags against a side high in the descend, slides on behind the plan, and
    stops low."""
    tracker = ExecutionTracker(plan, contact_tolerance=0.05, touchdown_window=0.05)
    high = descend_time_at_height(plan, 0.4)
    low = descend_time_at_height(plan, 0.04)
    brush = _held_back(tracker, plan, lambda t: min(t, high), until=high + 0.06)
    assert brush[-1].tracking_error > 0.05 and not any(s.contact or s.failure for s in brush)
    rest = _held_back(tracker, plan, lambda t: min(t - 0.06, low))
    assert rest[-1].contact and not rest[-1].failure


@pytest.mark.parametrize('window', [0.0, -0.1])
def test_a_touch_down_window_that_is_not_positive_is_refused(plan, window):
    with pytest.raises(ValueError, match='touchdown_window'):
        ExecutionTracker(plan, contact_tolerance=0.05, touchdown_window=window)


@pytest.mark.parametrize('contact', [-0.01, 0.2, 0.3])
def test_a_contact_tolerance_not_below_the_tracking_tolerance_is_refused(plan, contact):
    with pytest.raises(ValueError, match='contact_tolerance'):
        ExecutionTracker(plan, tracking_tolerance=0.2, contact_tolerance=contact)


def test_an_arm_that_enters_the_descend_already_lagging_has_failed_not_touched_down(plan):
    """A starved monitor loop sees a stuck arm first in the descend: that is a failure."""
    start, end = next((s, e) for name, s, e in plan.phases if name == 'descend')
    tracker = ExecutionTracker(plan, contact_tolerance=0.05)
    q_stuck, _ = plan.trajectory.state_at(0.1)
    first = tracker.update(0.02, 1.0, q_stuck)              # still on the plan
    assert not first.failure
    late = tracker.update(0.5 * (start + end) - 0.02, 1.0, q_stuck)   # the next look: descend
    assert late.phase == 'descend' and not late.contact
    assert 'tracking error' in late.failure
