"""The arm node's action server in one process against a fake cell: a joint-state publisher
that follows the published JointTrajectory (joints in shuffled order, plus a foreign one), a
speed-scaling publisher and the suction service."""

import math
import os
import threading
import time

# A domain of our own, before rclpy creates any context; DDS discovery on loopback only.
os.environ['ROS_DOMAIN_ID'] = str(120 + os.getpid() % 90)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import numpy as np  # noqa: E402
import pytest  # noqa: E402

rclpy = pytest.importorskip('rclpy')
from bpp_msgs.action import ExecutePlacement  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from bpp_arm.arm_node import ArmNode, yaw_from_quaternion  # noqa: E402
from bpp_arm.kinematics import JOINT_NAMES  # noqa: E402
from bpp_arm.layout import CellLayout  # noqa: E402

SPEED_PERCENT = 200.0


class FakeCell(Node):
    """Plays each received trajectory at the published speed scaling (linear between points)."""

    def __init__(self) -> None:
        super().__init__('fake_cell')
        self.q = CellLayout().ready_q()
        self.lock = threading.Lock()
        self.trajectories: list[JointTrajectory] = []
        self.suction_calls: list[bool] = []
        self.freeze_at: float | None = None
        self._active = None
        self.pub = self.create_publisher(JointState, '/joint_states', 10)
        self.scaling_pub = self.create_publisher(
            Float64, '/speed_scaling_state_broadcaster/speed_scaling', 10)
        self.create_subscription(JointTrajectory,
                                 '/scaled_joint_trajectory_controller/joint_trajectory',
                                 self._on_trajectory, 10)
        self.create_service(SetBool, '/cell/suction', self._on_suction)
        self.create_timer(0.005, self._tick)
        self.create_timer(0.1, lambda: self.scaling_pub.publish(Float64(data=SPEED_PERCENT)))

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        with self.lock:
            self.trajectories.append(msg)
            order = [msg.joint_names.index(n) for n in JOINT_NAMES]
            t = [0.0] + [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                         for p in msg.points]
            q = [self.q.copy()] + [np.array(p.positions)[order] for p in msg.points]
            self._active = (time.monotonic(), np.array(t), np.array(q))

    def _on_suction(self, request, response):
        self.suction_calls.append(bool(request.data))
        response.success = True
        return response

    def _tick(self) -> None:
        with self.lock:
            if self._active is not None:
                start, t, q = self._active
                tau = (time.monotonic() - start) * SPEED_PERCENT / 100.0
                if self.freeze_at is not None:
                    tau = min(tau, self.freeze_at)
                self.q = np.array([np.interp(tau, t, q[:, j]) for j in range(6)])
            q = self.q.copy()
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        # By name, never by position: reversed, with a joint the arm does not have.
        msg.name = list(reversed(JOINT_NAMES)) + ['conveyor_belt_joint']
        msg.position = [float(v) for v in q[::-1]] + [0.0]
        self.pub.publish(msg)


@pytest.fixture(scope='module')
def graph():
    rclpy.init()
    cell = FakeCell()
    arm = ArmNode(tracking_tolerance=0.4, joint_state_timeout=3.0)
    client_node = Node('test_client')
    client = ActionClient(client_node, ExecutePlacement, '/execute_placement')
    executor = MultiThreadedExecutor(num_threads=6)
    for n in (cell, arm, client_node):
        executor.add_node(n)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    assert client.wait_for_server(timeout_sec=10.0)
    yield cell, client
    # Stop spinning before anything is destroyed: destroying nodes under a spinning executor
    # can crash rclpy.
    executor.shutdown(timeout_sec=5.0)
    thread.join(timeout=5.0)
    client.destroy()
    for n in (cell, arm, client_node):
        n.destroy_node()
    rclpy.shutdown()


def make_goal(place=(0.6, 0.4, 0.2), place_frame='container_0', yaw=math.pi / 2):
    goal = ExecutePlacement.Goal()
    goal.box.id = 'b1'
    goal.box.size.x, goal.box.size.y, goal.box.size.z = 0.3, 0.2, 0.2
    # The pick station top in the cell's world: base (0.95, 0, -0.1) + box height.
    goal.pick_pose.header.frame_id = 'world'
    goal.pick_pose.pose.position.x, goal.pick_pose.pose.position.y = 0.95, 0.2
    goal.pick_pose.pose.position.z = 0.77 + 0.2
    goal.pick_pose.pose.orientation.w = 1.0
    goal.place_pose.header.frame_id = place_frame
    p = goal.place_pose.pose
    p.position.x, p.position.y, p.position.z = place
    p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return goal


def run_goal(client, goal, timeout=30.0):
    feedback = []
    sent = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(
        (f.feedback.phase, f.feedback.progress)))
    deadline = time.monotonic() + timeout
    while not sent.done():
        assert time.monotonic() < deadline, 'goal not answered'
        time.sleep(0.01)
    handle = sent.result()
    assert handle.accepted
    result = handle.get_result_async()
    while not result.done():
        assert time.monotonic() < deadline, 'no result in time'
        time.sleep(0.02)
    return result.result().result, feedback


def test_yaw_from_quaternion():
    assert yaw_from_quaternion(0, 0, math.sin(0.3), math.cos(0.3)) == pytest.approx(0.6)


def test_placement_succeeds_and_follows_the_driver_contract(graph):
    cell, client = graph
    n_before = len(cell.trajectories)
    cell.suction_calls.clear()
    result, feedback = run_goal(client, make_goal())
    assert result.success, result.reason
    assert result.reason == ''
    assert result.cycle_time > 1.0
    assert 0.0 <= result.max_tracking_error < 0.4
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
    assert result.max_tracking_error > 0.4
    # The plan, then the hold: one point at rest where the arm is.
    assert len(cell.trajectories) == n_before + 2
    hold = cell.trajectories[-1]
    assert len(hold.points) == 1 and max(abs(v) for v in hold.points[0].velocities) == 0.0
