"""The arm node on simulated time (use_sim_time) against bpp_arm.fake_driver as a simulator: it
owns /clock (4 simulated seconds per wall second), starts trajectories at their stamp and
stops its clock at each trajectory barrier until the node acknowledges the joint state there.

The node is slowed down at random (up to 40 ms of wall time per joint state it acts on, as a
busy machine does); the suction must still switch at the barrier instant itself, motion
timeouts and the cycle time are in simulated seconds, and the goal succeeds. (The wall-clock
path against the real driver's contract is test_arm_node.py.)"""

import os
import random
import time

# A domain of our own, before rclpy creates any context; DDS discovery on loopback only.
os.environ.setdefault('ROS_DOMAIN_ID', str(20 + os.getpid() % 90))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import numpy as np  # noqa: E402
import pytest  # noqa: E402

rclpy = pytest.importorskip('rclpy')

from bpp_arm.arm_node import ArmNode  # noqa: E402
from bpp_arm.execution import descend_time_at_height  # noqa: E402
from bpp_arm.fake_driver import (arm_against_driver, FakeDriver, placement_goal,  # noqa: E402
                                 run_goal, SIM_START)
from bpp_arm.ros_time import to_seconds  # noqa: E402
from bpp_arm.timing import barrier_times  # noqa: E402

SIM_SPEED = 4.0


@pytest.fixture(scope='module')
def sim_graph():
    # The node's clock follows the driver's before any goal (as in the graph, where the cell
    # publishes /clock from its start).
    with arm_against_driver(lambda: FakeDriver(sim_speed=SIM_SPEED),
                            lambda: ArmNode(use_sim_time=True, joint_state_timeout=3.0),
                            ready=lambda arm: arm._now() >= SIM_START,
                            what='the simulated clock') as (driver, arm, client):
        act = arm._act
        rng = random.Random(3)

        def slow_act(*args):
            time.sleep(rng.uniform(0.0, 0.04))   # a loaded machine: the node acts late
            return act(*args)

        arm._act = slow_act
        yield driver, client, arm


def _goal_end(driver, before: int, timeout: float = 10.0):
    """The driver's record of the next goal end acknowledged after `before` of them (the
    acknowledgement and the action's result travel apart: wait for it)."""
    deadline = time.monotonic() + timeout
    while len(driver.goals_ended) <= before and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(driver.goals_ended) > before, 'the goal\'s end was never acknowledged'
    return driver.goals_ended[before]


def _goal_stopped_in_descend(driver, client, arm, goal, height: float):
    """Run `goal` with the arm stopped in its descend `height` m above the place (the node's
    own plan of it, from where the arm is, home at the end): the parcel met something the
    heightmap did not show. Returns (result, feedback, trajectories before, goal ends before)."""
    plan = arm.plan_goal(goal, driver.q.copy(), arm.home)
    first, ended = len(driver.trajectories), len(driver.goals_ended)
    driver.freeze_index, driver.freeze_at = first, descend_time_at_height(plan, height)
    try:
        result, feedback = run_goal(client, goal, timeout=60.0)
    finally:
        driver.freeze_at = driver.freeze_index = None
    return result, feedback, first, ended


def _stamp(msg) -> float:
    return to_seconds(msg.header.stamp)


def test_suction_switches_at_the_barrier_instant_in_simulated_time(sim_graph):
    driver, client, _ = sim_graph
    driver.suction_calls.clear()
    driver.suction_times.clear()
    sim0, ended = driver.sim, len(driver.goals_ended)
    result, feedback = run_goal(client, placement_goal((0.6, 0.4, 0.2)), timeout=60.0)
    assert result.success, result.reason
    assert driver.suction_calls == [True, False]
    msg = driver.trajectories[-1]
    assert _stamp(msg) > sim0, 'a trajectory on simulated time is stamped ahead (its start)'
    start = driver.starts[-1]
    t = np.array([0.0] + [to_seconds(p.time_from_start) for p in msg.points])
    qd = np.array([np.zeros(6)] + [p.velocities for p in msg.points])
    barriers = start + barrier_times(t, qd)
    # Each call came while the clock stood at a barrier: at its instant, not a tick later
    # (a tick is 0.04 simulated s here, and the node was up to 0.16 s late).
    for when in driver.suction_times:
        assert np.min(np.abs(barriers - when)) < 1e-5, (when, barriers)
    assert driver.barrier_waits > 0, 'the clock never had to wait for the node'
    # The goal's end was acknowledged with the state it ended on (the cell's sync mode reads it).
    when, box, succeeded = _goal_end(driver, ended)
    assert (box, succeeded) == (placement_goal((0.6, 0.4, 0.2)).box.id, True)
    # Simulated seconds: the cycle covers the whole plan and ends by the state it ended on
    # (give or take the node's clock being a few 0.04 s ticks ahead), whatever the wall clock
    # took.
    assert t[-1] <= result.cycle_time <= when - sim0 + 0.25
    assert 0.0 <= result.max_tracking_error < 0.05


def test_a_parcel_that_touches_down_early_is_released_there_and_the_arm_retreats_home(
        sim_graph):
    driver, client, arm = sim_graph
    goal = placement_goal((0.5, 0.3, 0.2))
    driver.suction_calls.clear()
    # 4 cm above the place, inside the touch-down window: the node (slowed at random, and
    # skipping states it had no time for) has followed the descend for a while before the
    # parcel stops.
    result, feedback, first, ended = _goal_stopped_in_descend(driver, client, arm, goal, 0.04)
    assert result.success, result.reason
    assert driver.suction_calls == [True, False]   # let go where it stopped
    assert len(driver.trajectories) == first + 2   # the plan, then the retreat from there
    assert np.abs(driver.q - arm.home).max() < 0.02
    phases = [p for p, _ in feedback]
    assert phases.index('descend') < phases.index('release') < phases.index('retreat')
    assert 0.05 < result.max_tracking_error < 0.2
    assert _goal_end(driver, ended)[1:] == (goal.box.id, True)


def test_a_parcel_stopped_high_in_its_descend_is_not_let_go_there(sim_graph):
    """Stopped 30 cm above its place (brushing a side, not on a surface), the parcel is held:
    letting go would drop it; the goal fails on the tracking error."""
    driver, client, arm = sim_graph
    goal = placement_goal((0.5, 0.3, 0.2))
    result, _, _, ended = _goal_stopped_in_descend(driver, client, arm, goal, 0.3)
    # A touch-down would have let go and retreated: a success.
    assert not result.success and 'tracking error' in result.reason
    assert 'descend' in result.reason
    assert _goal_end(driver, ended)[1:] == (goal.box.id, False)


def test_a_stuck_arm_fails_on_simulated_time(sim_graph):
    driver, client, arm = sim_graph
    # From home: the previous test's goal failed with the arm in its descend.
    driver.place_arm(arm.home)
    time.sleep(0.1)
    before = driver.q.copy()
    driver.freeze_at, ended = 0.6, len(driver.goals_ended)
    try:
        # Stuck where it stands: the freeze must not move the arm back along the trajectory
        # that already ended (it did: the next plan then started inside the container).
        time.sleep(0.1)
        assert np.abs(driver.q - before).max() < 1e-9
        result, _ = run_goal(client, placement_goal((0.4, 0.3, 0.2)), timeout=60.0)
    finally:
        driver.freeze_at = None
    assert not result.success
    assert 'tracking error' in result.reason
    # Failed on a state the clock stood at: the simulator knows before it steps past it.
    assert _goal_end(driver, ended)[2] is False
