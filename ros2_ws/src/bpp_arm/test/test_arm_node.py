"""The arm node's action server in one process against bpp_arm.fake_driver: a joint-state
publisher that follows the published JointTrajectory (joints in reversed order, plus a foreign
one), a speed-scaling publisher (200%, so goals run twice as fast) and the suction service.
The node runs the two-container cell (n_containers 2): goals go into container_0 and
container_1."""

import math
import os

# A domain of our own, before rclpy creates any context; DDS discovery on loopback only.
os.environ.setdefault('ROS_DOMAIN_ID', str(120 + os.getpid() % 90))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import numpy as np  # noqa: E402
import pytest  # noqa: E402

rclpy = pytest.importorskip('rclpy')

from bpp_arm.arm_node import ArmNode, yaw_from_quaternion  # noqa: E402
from bpp_arm.kinematics import forward, JOINT_NAMES  # noqa: E402
from bpp_arm.layout import CellLayout, pose_matrix  # noqa: E402
from bpp_arm.fake_driver import (arm_against_driver, FakeDriver, placement_goal,  # noqa: E402
                                 run_goal)

SPEED_PERCENT = 200.0


@pytest.fixture(scope='module')
def running():
    # The node integrates plan time with the driver's speed scaling: start the goals only once
    # it has heard the 200%, as a real cell's driver has been publishing long before.
    with arm_against_driver(lambda: FakeDriver(SPEED_PERCENT),
                            # tracking 0.2 rad
                            lambda: ArmNode(joint_state_timeout=3.0, n_containers=2),
                            ready=lambda arm: arm.speed_scaling == SPEED_PERCENT / 100.0,
                            what='the 200 % speed scaling') as (cell, arm, client):
        yield cell, arm, client


@pytest.fixture(scope='module')
def graph(running):
    cell, _, client = running
    return cell, client


@pytest.fixture(scope='module')
def arm(running):
    return running[1]


def make_goal(place=(0.6, 0.4, 0.2), place_frame='container_0'):
    return placement_goal(place, place_frame)


def test_yaw_from_quaternion():
    assert yaw_from_quaternion(0, 0, math.sin(0.3), math.cos(0.3)) == pytest.approx(0.6)


# Driver, node and client share one Python process here (a real driver runs in its own).
# Two artefacts of that made about half the first attempts fail (measured 2026-12-15): the
# fake driver's trajectory callback running late while the node's plan clock started at
# publish, and a thread switch between the driver reading its clock for a position and for the
# position's stamp (states stamped 0.3 s late read as a 0.3-1.3 rad tracking error). The driver
# now plays from the publish time and stamps with the reading it computed from: 14 runs of
# this module, no failure. The reruns stay as a margin for a loaded machine.
@pytest.mark.flaky(reruns=2)
def test_placement_succeeds_and_follows_the_driver_contract(graph):
    cell, client = graph
    n_before = len(cell.trajectories)
    cell.suction_calls.clear()
    result, feedback = run_goal(client, make_goal())
    assert result.success, result.reason
    assert result.reason == ''
    assert result.cycle_time > 1.0
    assert 0.0 <= result.max_tracking_error < 0.2
    phases = [p for p, _ in feedback]
    for name in ('planning', 'approach', 'pick', 'lift', 'transfer', 'descend', 'release',
                 'retreat'):
        assert name in phases
    assert all(0.0 <= f <= 1.0 for _, f in feedback)
    assert cell.suction_calls == [True, False]
    assert len(cell.trajectories) == n_before + 1
    msg = cell.trajectories[-1]
    assert sorted(msg.joint_names) == sorted(JOINT_NAMES)
    times = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points]
    assert times[0] > 0 and all(b > a for a, b in zip(times, times[1:]))
    assert all(len(p.positions) == len(p.velocities) == len(p.accelerations) == 6
               for p in msg.points)
    assert max(abs(v) for v in msg.points[-1].velocities) == 0.0


def test_unreachable_goal_fails_before_anything_moves(graph):
    cell, client = graph
    n_before = len(cell.trajectories)
    cell.suction_calls.clear()
    result, _ = run_goal(client, make_goal(place=(0.0, 0.0, 0.0), place_frame='base'))
    assert not result.success
    assert 'no IK solution' in result.reason or 'planning failed' in result.reason
    assert len(cell.trajectories) == n_before
    assert cell.suction_calls == []


def test_unknown_frame_is_named(graph):
    cell, client = graph
    result, _ = run_goal(client, make_goal(place_frame='container_7'))
    assert not result.success and 'container_7' in result.reason


def test_stuck_arm_is_held_and_the_goal_fails(graph):
    cell, client = graph
    cell.freeze_at = 0.6
    try:
        n_before = len(cell.trajectories)
        result, _ = run_goal(client, make_goal(place=(0.4, 0.3, 0.2)))
    finally:
        cell.freeze_at = None
    assert not result.success
    assert 'tracking error' in result.reason
    assert result.max_tracking_error > 0.2
    # The plan, then the hold: one point at rest where the arm is.
    assert len(cell.trajectories) == n_before + 2
    hold = cell.trajectories[-1]
    assert len(hold.points) == 1 and max(abs(v) for v in hold.points[0].velocities) == 0.0


def test_the_node_has_a_frame_for_each_container(arm):
    layout = CellLayout.for_cell(2)
    assert {'base', 'base_link', 'container_0', 'container_1', 'world'} <= set(arm.frames)
    for k in range(2):
        np.testing.assert_allclose(arm.frames[f'container_{k}'],
                                   pose_matrix(*layout.container_poses[k]))
    assert arm.layout.container_poses == layout.container_poses
    assert list(arm.get_parameter('frame_ids').value) == ['container_0', 'container_1', 'world']


@pytest.mark.flaky(reruns=2)
def test_a_placement_in_container_1_is_planned_into_container_1(graph):
    cell, client = graph
    place = (0.6, 0.4, 0.2)
    result, _ = run_goal(client, make_goal(place=place, place_frame='container_1'))
    assert result.success, result.reason
    # The trajectory passes through the box top in container 1, seen from base.
    msg = cell.trajectories[-1]
    order = [list(msg.joint_names).index(n) for n in JOINT_NAMES]
    q = np.array([p.positions for p in msg.points])[:, order]
    poses = forward(q)
    tcp = poses[:, :3, 3] + CellLayout().tcp_offset * poses[:, :3, 2]
    target = CellLayout.for_cell(2).container_to_base(np.array(place), 1)
    assert np.linalg.norm(tcp - target, axis=1).min() < 2e-3


def test_a_goal_with_a_grasp_offset_is_planned_with_the_cup_off_the_centre(arm):
    # The cup 5 cm along the parcel's x off its top-face centre: the node's plan picks there
    # and sets the cup down 5 cm off the place along the parcel's x at the place yaw.
    goal = make_goal()
    goal.grasp_offset.x = 0.05
    plan = arm.plan_goal(goal, arm.home, arm.home)
    centred = arm.plan_goal(make_goal(), arm.home, arm.home)

    def tcp(p, key):
        pose = forward(p.waypoints[key])
        return pose[:3, 3] + CellLayout().tcp_offset * pose[:3, 2], pose
    (pick, _), (pick0, _) = tcp(plan, 'pick'), tcp(centred, 'pick')
    np.testing.assert_allclose(pick - pick0, [0.05, 0.0, 0.0], atol=1e-4)   # pick yaw 0
    (place, pose), (place0, _) = tcp(plan, 'place'), tcp(centred, 'place')
    turn = math.atan2(pose[1, 0], pose[0, 0])    # the tool's yaw there: the parcel's x
    assert np.linalg.norm((place - place0)[:2]) == pytest.approx(0.05, abs=1e-4)
    np.testing.assert_allclose(np.abs((place - place0)[:2] @ [math.cos(turn), math.sin(turn)]),
                               0.05, atol=1e-4)


def test_explicit_frames_replace_the_layout_and_must_match_n_containers(running):
    with pytest.raises(ValueError, match='1 container frame.*n_containers is 2'):
        ArmNode(n_containers=2, frame_ids=['container_0', 'world'],
                frame_poses=[-0.6, 0.25, -0.85, 0.0, 0.0, -0.2, -0.87, 0.0])
    with pytest.raises(ValueError, match="out of the UR10's reach"):
        ArmNode(n_containers=3)
