"""A stand-in for the UR driver and the cell's suction, for tests and the node benchmark.

`FakeDriver` plays each JointTrajectory it receives on the driver's topic at its speed scaling
(linear between points, from where the arm is), publishes /joint_states (joints by name, in
reversed order, plus a foreign joint, as a reminder that consumers index by name), publishes the
speed scaling in percent and serves the std_srvs/SetBool suction service. `freeze_at` stops the
arm at a trajectory time (a stuck arm, or with `freeze_index` one trajectory only: a parcel that
touches down early); set after the arm passed that time (or after its trajectory ended), it
stops the arm where it is, never moving it back. `measure_node_cycles` runs the arm node
against it in one process and returns what each ExecutePlacement goal reported.

With `sim_speed` it is a simulator instead: it owns a simulated clock (/clock) that runs
sim_speed simulated seconds per wall second, stamps the joint states with it, starts each
trajectory at its header stamp (on arrival if later; the start is echoed on
/cell/trajectory_start) and stops the clock at each of the trajectory's barriers until
the arm node acknowledges the joint state there (as the simulated cell does), and records the
simulated time of every suction call.
"""

from __future__ import annotations

from contextlib import contextmanager
import math
import os
import threading
import time
from typing import Callable

from bpp_msgs.action import ExecutePlacement
from bpp_msgs.msg import ArmLockstep
import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from bpp_arm.kinematics import JOINT_NAMES
from bpp_arm.layout import CellLayout, world_pose_in_base
from bpp_arm.ros_time import time_msg, to_seconds
from bpp_arm.timing import barrier_times

SIM_START = 100.0   # simulated seconds on the clock when a simulating FakeDriver starts


class FakeDriver(Node):
    def __init__(self, speed_percent: float = 100.0, q0: np.ndarray | None = None,
                 suction_service: str = '/cell/suction', sim_speed: float | None = None,
                 lockstep_topic: str = '/arm/processed_time') -> None:
        super().__init__('fake_driver')
        self.speed_percent = speed_percent
        self.sim_speed = sim_speed
        self.sim = SIM_START
        self.acked = -math.inf
        self.barriers: list[float] = []
        self.suction_times: list[float] = []   # simulated time of each suction call
        self.starts: list[float] = []          # simulated time each trajectory started
        self.barrier_waits = 0                 # ticks the clock stood at a barrier
        self.goals_ended: list[tuple[float, str, bool]] = []   # (stamp, box, succeeded) acked
        if sim_speed is not None:
            self.clock_pub = self.create_publisher(Clock, '/clock', 10)
            self.start_pub = self.create_publisher(Clock, '/cell/trajectory_start', 10)
            self.create_subscription(ArmLockstep, lockstep_topic, self._on_ack, 10)
        self.q = CellLayout().ready_q() if q0 is None else np.asarray(q0, float)
        self.lock = threading.Lock()
        self.trajectories: list[JointTrajectory] = []
        self.suction_calls: list[bool] = []
        self.freeze_at: float | None = None
        self.freeze_index: int | None = None   # freeze only the trajectory with this index
        self._active = None
        self._played = 0.0   # trajectory time the arm has reached on the active trajectory
        self.pub = self.create_publisher(JointState, '/joint_states', 10)
        self.scaling_pub = self.create_publisher(
            Float64, '/speed_scaling_state_broadcaster/speed_scaling', 10)
        self.create_subscription(JointTrajectory,
                                 '/scaled_joint_trajectory_controller/joint_trajectory',
                                 self._on_trajectory, 10)
        self.create_service(SetBool, suction_service, self._on_suction)
        # 100 Hz: a Python driver, its subscriber and the node share one process (and its GIL)
        # in the tests; 200 Hz there made every callback, joint states included, run late.
        self.create_timer(0.01, self._tick)
        self.create_timer(0.1, lambda: self.scaling_pub.publish(
            Float64(data=float(self.speed_percent))))

    def _on_trajectory(self, msg: JointTrajectory, info: dict) -> None:
        """Plays from when the message was published (the middleware's source timestamp), not
        from when this callback ran: sharing one Python process with the node, the callback
        can run late, where a driver in its own process (the real one) starts within
        milliseconds. rclpy passes `info` because the callback takes two arguments."""
        now_ns = self._now_ns()
        if self.sim_speed is not None:
            stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            start_ns = max(stamp_ns, now_ns)   # the stamp says when; late: now
            self.starts.append(start_ns * 1e-9)
            self.start_pub.publish(Clock(clock=time_msg(start_ns * 1e-9)))
        else:
            source_ns = info.get('source_timestamp', 0) if isinstance(info, dict) else 0
            # The source stamp is the system clock, as this node's clock: a stamp more than
            # 5 s off is another clock, so start now.
            start_ns = source_ns if 0 <= now_ns - source_ns <= 5_000_000_000 else now_ns
        with self.lock:
            self.trajectories.append(msg)
            order = [msg.joint_names.index(n) for n in JOINT_NAMES]
            t = [0.0] + [to_seconds(p.time_from_start)
                         for p in msg.points]
            q = [self.q.copy()] + [np.array(p.positions)[order] for p in msg.points]
            self._active = (start_ns, np.array(t), np.array(q))
            self._played = 0.0
            if self.sim_speed is not None and all(len(p.velocities) == 6 for p in msg.points):
                qd = [np.zeros(6)] + [np.array(p.velocities) for p in msg.points]
                self.barriers = sorted(start_ns * 1e-9 + barrier_times(np.array(t),
                                                                       np.array(qd)))

    def _now_ns(self) -> int:
        if self.sim_speed is None:
            return self.get_clock().now().nanoseconds
        return int(round(self.sim * 1e9))

    def _on_ack(self, msg: ArmLockstep) -> None:
        self.acked = max(self.acked, to_seconds(msg.stamp))
        if msg.goal_ended:
            self.goals_ended.append((to_seconds(msg.stamp), msg.box_id, msg.goal_succeeded))

    def _on_suction(self, request, response):
        self.suction_calls.append(bool(request.data))
        self.suction_times.append(self.sim)
        response.success = True
        return response

    def _advance_sim(self) -> None:
        """One tick of the simulated clock, unless it stands at a barrier not yet acked."""
        step = 0.01 * self.sim_speed
        with self.lock:
            while self.barriers and self.acked >= self.barriers[0]:
                self.barriers.pop(0)
            if self.barriers and self.sim + step > self.barriers[0]:
                if self.sim < self.barriers[0]:
                    self.sim = self.barriers[0] + 1e-6   # the state at the barrier goes out
                else:
                    self.barrier_waits += 1
                    return
            else:
                self.sim += step
        self.clock_pub.publish(Clock(clock=time_msg(self.sim)))

    def place_arm(self, q: np.ndarray) -> None:
        """Put the arm at q at once, the trajectory it followed dropped (a test's reset)."""
        with self.lock:
            self._active, self._played = None, 0.0
            self.q = np.asarray(q, float).copy()

    def _tick(self) -> None:
        if self.sim_speed is not None:
            self._advance_sim()
        # One clock reading for the position and its stamp: read apart, a thread switch
        # between them (the GIL, shared with the node in tests) stamped positions 0.3 s late.
        now_ns = self._now_ns()
        with self.lock:
            if self._active is not None:
                start_ns, t, q = self._active
                tau = max(0.0, (now_ns - start_ns) * 1e-9 * self.speed_percent / 100.0)
                if self.freeze_at is not None and self.freeze_index in (
                        None, len(self.trajectories) - 1):
                    # Stuck where it is: a freeze set after the arm passed freeze_at (or after
                    # the trajectory ended) holds it there, never back along the trajectory.
                    tau = min(tau, max(self.freeze_at, self._played))
                self._played = max(self._played, tau)
                self.q = np.array([np.interp(tau, t, q[:, j]) for j in range(6)])
            q = self.q.copy()
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
        msg.name = list(reversed(JOINT_NAMES)) + ['conveyor_belt_joint']
        msg.position = [float(v) for v in q[::-1]] + [0.0]
        self.pub.publish(msg)


def placement_goal(place: tuple[float, float, float], place_frame: str = 'container_0',
                   yaw: float = math.pi / 2, box_height: float = 0.2) -> ExecutePlacement.Goal:
    """A goal for a 0.3 x 0.2 x h box waiting at the default pick station (world frame)."""
    layout = CellLayout()
    goal = ExecutePlacement.Goal()
    goal.box.id = 'b1'
    goal.box.size.x, goal.box.size.y, goal.box.size.z = 0.3, 0.2, box_height
    # bpp_sim's world, as the cell's layout puts it (yaw 0).
    top = layout.pick_tcp(box_height) - np.asarray(world_pose_in_base()[:3])
    goal.pick_pose.header.frame_id = 'world'
    goal.pick_pose.pose.position.x, goal.pick_pose.pose.position.y = top[0], top[1]
    goal.pick_pose.pose.position.z = top[2]
    goal.pick_pose.pose.orientation.w = 1.0
    goal.place_pose.header.frame_id = place_frame
    p = goal.place_pose.pose
    p.position.x, p.position.y, p.position.z = place
    p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return goal


def run_goal(client, goal, timeout: float = 60.0):
    """Send a goal and wait: (result, [(phase, progress), ...])."""
    feedback = []
    sent = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(
        (f.feedback.phase, f.feedback.progress)))
    deadline = time.monotonic() + timeout
    while not sent.done():
        if time.monotonic() > deadline:
            raise TimeoutError('the goal was not answered')
        time.sleep(0.01)
    handle = sent.result()
    if not handle.accepted:
        raise RuntimeError('the goal was rejected')
    result = handle.get_result_async()
    while not result.done():
        if time.monotonic() > deadline:
            raise TimeoutError('no result in time')
        time.sleep(0.02)
    return result.result().result, feedback


@contextmanager
def arm_against_driver(make_driver: Callable[[], 'FakeDriver'], make_arm: Callable[[], Node],
                       ready: Callable[[Node], bool] | None = None, what: str = 'ready',
                       timeout: float = 10.0):
    """The arm node and an ExecutePlacement client against a FakeDriver, in this process:
    rclpy initialised here, the driver spinning on an executor thread of its own (as a real
    driver runs in its own process: sharing the node's executor, its trajectory callback can
    wait behind the node's threads), the node and the client on a multi-threaded one. Waits
    for the action server, for `ready(arm)` (what: its name in the error) and for the driver
    to subscribe to the trajectories; yields (driver, arm, client). Stops spinning before
    anything is destroyed (destroying nodes under a spinning executor can crash rclpy)."""
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.executors import SingleThreadedExecutor

    from bpp_arm.ros_main import HandOffExecutor

    rclpy.init()
    driver, arm = make_driver(), make_arm()
    client_node = Node('arm_test_client')
    client = ActionClient(client_node, ExecutePlacement, '/execute_placement')
    driver_executor, executor = SingleThreadedExecutor(), HandOffExecutor(num_threads=6)
    driver_executor.add_node(driver)
    for n in (arm, client_node):
        executor.add_node(n)
    threads = [threading.Thread(target=e.spin, daemon=True) for e in (driver_executor, executor)]
    for t in threads:
        t.start()
    try:
        if not client.wait_for_server(timeout_sec=timeout):
            raise RuntimeError('the arm node action server did not come up')
        deadline = time.monotonic() + timeout
        while ready is not None and not ready(arm) and time.monotonic() < deadline:
            time.sleep(0.02)
        if ready is not None and not ready(arm):
            raise RuntimeError(f'the arm node never got {what}')
        while arm.traj_pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        if arm.traj_pub.get_subscription_count() < 1:
            raise RuntimeError('the fake driver never subscribed to the trajectories')
        yield driver, arm, client
    finally:
        for e in (executor, driver_executor):
            e.shutdown(timeout_sec=5.0)
        for t in threads:
            t.join(timeout=5.0)
        client.destroy()
        for n in (driver, arm, client_node):
            n.destroy_node()
        rclpy.shutdown()


def measure_node_cycles(places: list[tuple[float, float, float]],
                        speed_percent: float = 100.0) -> list[dict]:
    """Run the arm node against a FakeDriver in this process (own ROS domain, loopback) and
    execute one goal per place (container_0 frame, box top); what each goal returned."""
    os.environ.setdefault('ROS_DOMAIN_ID', str(120 + os.getpid() % 90))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    from bpp_arm.arm_node import ArmNode

    out = []
    with arm_against_driver(lambda: FakeDriver(speed_percent), ArmNode) as (_, _, client):
        for place in places:
            result, feedback = run_goal(client, placement_goal(place))
            out.append({'place': list(place), 'success': bool(result.success),
                        'reason': result.reason, 'cycle_time_s': result.cycle_time,
                        'max_tracking_error_rad': result.max_tracking_error,
                        'feedback_messages': len(feedback)})
    return out
