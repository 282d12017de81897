"""The arm node: an ExecutePlacement action server that speaks the real UR driver's interfaces.

For each goal it converts the pick and place poses to the UR `base` frame, plans with
bpp_arm.planning (a failure ends the goal with its reason before anything moves), publishes one
trajectory_msgs/JointTrajectory, follows /joint_states by joint name against the plan, switches
the suction at the planned times, and ends the goal with success, reason, cycle time and the
largest tracking error. A tracking error, a suction failure or a timeout holds the arm (a
trajectory to where it is) and fails the goal.

Two clocks, one code path each:
- wall time (`use_sim_time` false: the real UR driver): the trajectory starts on arrival (stamp
  0); the node checks the states at monitor_rate, its trajectory clock advances by the driver's
  speed scaling, and each state is compared with the plan at its header stamp, so a late
  message is not an error.
- simulated time (`use_sim_time` true: the simulated cell owns /clock): the trajectory is
  stamped trajectory_lead ahead and starts then; the node acts on each joint state as it
  comes, at the simulated time of its stamp, and acknowledges it on [lockstep_topic]
  (bpp_msgs/ArmLockstep, which also says when a goal ended on that state). The cell waits at
  the trajectory's barriers (the start of each dwell, where the suction is switched) for that
  acknowledgement, so the suction acts at the same simulated instant whatever the machine's
  load; in sync mode it also waits at every joint state while a trajectory runs, and after a
  goal that ended without success until the box's outcome comes. Timeouts about motion are
  in simulated time; the joint-state and service timeouts stay on the wall clock (is the peer
  alive?). The simulator echoes on [trajectory_start_topic] when it started each trajectory
  (on arrival if it came after its stamp), and the node follows it from there.

Interfaces (parameters in brackets):
  action      /execute_placement (bpp_msgs/action/ExecutePlacement) [action_name]
  publishes   /scaled_joint_trajectory_controller/joint_trajectory [trajectory_topic]
  subscribes  /joint_states [joint_states_topic],
              /speed_scaling_state_broadcaster/speed_scaling (std_msgs/Float64, percent)
              [speed_scaling_topic]
  suction     [suction_interface] 'set_bool': std_srvs/SetBool on [suction_service]
              (simulation, default /cell/suction); 'ur_set_io': ur_msgs/SetIO on
              /io_and_status_controller/set_io, digital out [suction_pin] (the real cell; needs
              ur_msgs, which the wheel environment lacks); 'none': no suction calls.

Frames: goals may be stamped in `base`, `base_link` (pi about z) or any frame listed in
[frame_ids] with its pose in base in [frame_poses] (x, y, z, yaw per frame). The defaults are
the simulated cell's, from bpp_arm.layout: `container_0` .. `container_<N-1>` for
[n_containers] containers of [container_size], and bpp_sim's `world`; explicit [frame_ids] /
[frame_poses] replace them (the container frames must stay container_0 .. container_<N-1>). A
place in container_k's frame goes into container k: the whole transfer clears that container's
walls ([wall_height] above its floor), and any other container the parcel passes over its own.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import os
import threading
import time

from bpp_msgs.action import ExecutePlacement
from bpp_msgs.msg import ArmLockstep
import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from bpp_arm.execution import ExecutionSettings, ExecutionTracker
from bpp_arm.kinematics import robot_params, T_BASE_LINK_BASE
from bpp_arm.layout import (CellLayout, container_frame_index, container_frames,
                            DEFAULT_CONTAINER_SIZE, MAX_CONTAINERS, pose_matrix)
from bpp_arm.planning import (PickPlaceConfig, plan_pick_and_place, plan_retreat,
                              PlanningError)
from bpp_arm.ros_main import spin_node
from bpp_arm.ros_time import duration_msg, time_msg, to_seconds
from bpp_arm.timing import SampledTrajectory

EXECUTION = ExecutionSettings()   # the execution parameters' defaults
DEFAULT_TRAJECTORY_TOPIC = '/scaled_joint_trajectory_controller/joint_trajectory'
DEFAULT_SPEED_SCALING_TOPIC = '/speed_scaling_state_broadcaster/speed_scaling'


def to_joint_trajectory(trajectory: SampledTrajectory, joint_names: list[str] | None = None
                        ) -> JointTrajectory:
    """trajectory_msgs/JointTrajectory with positions, velocities and accelerations for every
    point; header stamp 0 (the controller starts it on arrival). The t = 0 sample (the current
    position) is left out: the controller starts from where the arm is, and every
    time_from_start is then > 0."""
    msg = JointTrajectory()
    msg.joint_names = list(joint_names or trajectory.joint_names)
    points = []
    first = 1 if len(trajectory.t) > 1 and trajectory.t[0] <= 0.0 else 0
    for t, p, v, a in zip(trajectory.t[first:], trajectory.positions[first:],
                          trajectory.velocities[first:], trajectory.accelerations[first:]):
        points.append(JointTrajectoryPoint(positions=p.tolist(), velocities=v.tolist(),
                                           accelerations=a.tolist(),
                                           time_from_start=duration_msg(float(t))))
    msg.points = points
    return msg


def hold_trajectory(q: np.ndarray, joint_names: list[str], settle: float = 0.2
                    ) -> JointTrajectory:
    """A one-point trajectory to the current position at rest: the arm stops where it is."""
    msg = JointTrajectory()
    msg.joint_names = list(joint_names)
    msg.points = [JointTrajectoryPoint(positions=[float(x) for x in q],
                                       velocities=[0.0] * len(q), accelerations=[0.0] * len(q),
                                       time_from_start=duration_msg(settle))]
    return msg


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass
class TouchDown:
    """The held parcel touched down early and was let go (see contact_tolerance)."""
    q: np.ndarray
    error: float


class ArmNode(Node):
    """ExecutePlacement action server; keyword arguments override parameters (tests)."""

    def __init__(self, **overrides) -> None:
        super().__init__('arm_node', parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        d = self.declare_parameter
        d('n_containers', 1, ParameterDescriptor(
            description='containers in the cell: the default frames are container_0 .. '
                        'container_<N-1> where bpp_arm.layout puts them (the simulated cell\'s '
                        'layout; 2: the second beside the arm on its -y side)',
            integer_range=[IntegerRange(from_value=1, to_value=MAX_CONTAINERS, step=1)]))
        d('container_size', list(DEFAULT_CONTAINER_SIZE), ParameterDescriptor(
            description='inner length, width, wall height of each container (m): the default '
                        'frames\' layout and the footprints the transfer clears'))
        cell = CellLayout.for_cell(int(self._p('n_containers')),
                                   [float(v) for v in self._p('container_size')])
        frames = cell.frames()
        d('robot', 'ur10')
        d('joint_prefix', '')
        d('action_name', '/execute_placement')
        d('trajectory_topic', DEFAULT_TRAJECTORY_TOPIC)
        d('joint_states_topic', '/joint_states')
        d('speed_scaling_topic', DEFAULT_SPEED_SCALING_TOPIC)
        d('suction_interface', 'set_bool')
        d('suction_service', '/cell/suction')
        d('suction_pin', 0)
        d('tcp_offset', cell.tcp_offset)
        d('frame_ids', list(frames), ParameterDescriptor(
            description='frames a goal may be stamped in besides base and base_link (default: '
                        'container_0 .. container_<N-1> and world)'))
        d('frame_poses', [v for pose in frames.values() for v in pose], ParameterDescriptor(
            description='x, y, z (m), yaw (rad) in base of each of frame_ids, 4 numbers per '
                        'frame (default: bpp_arm.layout\'s cell)'))
        d('wall_height', cell.container_size[2])
        d('clearance', 0.05)
        d('approach_height', 0.10)
        d('acceleration', 5.0)
        d('jerk', 1000.0)
        d('velocity_scale', 1.0)
        d('sample_dt', 0.02)
        d('tracking_tolerance', EXECUTION.tracking_tolerance)
        d('lag_window', EXECUTION.lag_window)
        d('settle_tolerance', EXECUTION.settle_tolerance)
        d('goal_timeout', 0.0)  # 0: twice the planned duration + 5 s
        d('joint_state_timeout', 2.0)
        d('service_timeout', 2.0)
        d('monitor_rate', 50.0)
        d('lockstep_topic', '/arm/processed_time')
        d('trajectory_start_topic', '/cell/trajectory_start')
        d('trajectory_lead', 0.1)
        # A force-guarded place (bpp_arm.execution.ExecutionSettings says how). 0: off.
        d('contact_tolerance', EXECUTION.contact_tolerance)
        d('touchdown_window', EXECUTION.touchdown_window, ParameterDescriptor(
            description='a touch-down (contact_tolerance) counts only with the TCP at most this '
                        'high above the planned place (m): higher up the lag is the parcel '
                        'brushing a wall or a neighbour\'s side on its way down, and letting '
                        'go there would drop it from that height',
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=2.0)]))
        # Where every cycle ends: above the pick station, out of the cameras' view. A goal
        # that failed leaves the arm where it stopped; the next cycle brings it back here.
        d('home_joints', [float(v) for v in cell.ready_q()])
        # The planning scene (bpp_arm.collision): every plan is checked for the arm's links,
        # the tool and the held parcel against every container, its stack (from the agent's
        # observed heightmaps on heightmap_topic, frame container_k), the conveyor and the
        # pedestal; nothing moves before the check passes.
        d('collision_check', True)
        d('collision_clearance', 0.01)
        d('tool_radius', 0.03)
        d('heightmap_topic', '/agent/heightmap/observed')
        p = self._p
        self.sim_time = bool(p('use_sim_time'))
        self.robot = robot_params(p('robot')).name
        self.joint_names = robot_params(self.robot).joint_names(p('joint_prefix'))
        table = self._frame_table(list(p('frame_ids')), list(p('frame_poses')))
        self.frames = {'base': np.eye(4), 'base_link': np.linalg.inv(T_BASE_LINK_BASE),
                       **{name: pose_matrix(*pose) for name, pose in table.items()}}
        length, width, _ = (float(v) for v in p('container_size'))
        self.layout = CellLayout(container_size=(length, width, float(p('wall_height'))),
                                 container_poses=container_frames(table),
                                 tcp_offset=float(p('tcp_offset')))
        if self.layout.n_containers != int(p('n_containers')):
            raise ValueError(f'frame_ids name {self.layout.n_containers} container frame(s), '
                             f'n_containers is {p("n_containers")}')
        self.config = PickPlaceConfig(
            robot=self.robot, tcp_offset=float(p('tcp_offset')),
            approach_height=float(p('approach_height')), clearance=float(p('clearance')),
            acceleration=float(p('acceleration')), jerk=float(p('jerk')),
            velocity_scale=float(p('velocity_scale')), sample_dt=float(p('sample_dt')))
        self.config.limits()
        home = [float(v) for v in p('home_joints')]
        if len(home) not in (0, len(self.joint_names)):
            raise ValueError(f'home_joints needs {len(self.joint_names)} joint positions '
                             f'(rad, in the order {self.joint_names}) or none (each cycle '
                             f'ends where it started), got {len(home)}')
        self.home = np.array(home) if home else None
        self.group = ReentrantCallbackGroup()
        self.lock = threading.Lock()
        self.joint_positions: dict[str, float] = {}
        self.joint_velocities: dict[str, float] = {}
        self.joint_stamp = 0.0          # monotonic time the latest state arrived
        self.joint_measured = 0.0       # its header stamp (ROS clock, s; 0: unstamped)
        self.joint_count = 0            # states received (the simulated-time loop waits on it)
        self.new_state = threading.Condition(self.lock)
        self.speed_scaling = 1.0
        self.busy = False
        self.traj_pub = self.create_publisher(JointTrajectory, p('trajectory_topic'), 10)
        self.ack_pub = self.create_publisher(
            ArmLockstep, p('lockstep_topic'),
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)) \
            if self.sim_time and p('lockstep_topic') else None
        self.started_at: float | None = None   # the simulator's echo of a trajectory's start
        self.last_acted = 0.0                  # stamp of the latest joint state acted on
        self._unacked: float | None = None      # a touch-down's state, acknowledged later
        if self.sim_time and p('trajectory_start_topic'):
            self.create_subscription(Clock, p('trajectory_start_topic'), self._on_started,
                                     QoSProfile(depth=10,
                                                reliability=ReliabilityPolicy.RELIABLE),
                                     callback_group=self.group)
        # Only the newest joint state matters: best effort, depth 1, so a busy executor never
        # works through a backlog of old states (they would read as tracking error).
        self.create_subscription(JointState, p('joint_states_topic'), self._on_joints,
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                                            history=HistoryPolicy.KEEP_LAST),
                                 callback_group=self.group)
        self.create_subscription(Float64, p('speed_scaling_topic'), self._on_scaling, 10,
                                 callback_group=self.group)
        self.scene = None
        # container -> (stamp s, heightmap m) of its latest observed heightmap
        self.stacks: dict[int, tuple[float, np.ndarray]] = {}
        if p('collision_check'):
            from bpp_arm.collision import CollisionConfig, PlanningScene
            self.scene = PlanningScene(self.layout, self.robot, CollisionConfig(
                clearance=float(p('collision_clearance')),
                tool_radius=float(p('tool_radius'))))
            if p('heightmap_topic'):
                self.create_subscription(Image, p('heightmap_topic'), self._on_heightmap, 10,
                                         callback_group=self.group)
        self.suction = self._make_suction(p('suction_interface'))
        self.server = ActionServer(
            self, ExecutePlacement, p('action_name'), execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=self.group)
        self.get_logger().info(f'{self.robot} arm ready: action {p("action_name")}, '
                               f'trajectories on {p("trajectory_topic")}')

    def _p(self, name: str):
        return self.get_parameter(name).value

    @staticmethod
    def _frame_table(ids: list[str], poses: list[float]) -> dict[str, list[float]]:
        if len(poses) != 4 * len(ids):
            raise ValueError(f'frame_poses needs 4 numbers (x, y, z, yaw) per frame id: '
                             f'{len(ids)} ids, {len(poses)} numbers')
        return {name: [float(v) for v in poses[4 * k:4 * k + 4]] for k, name in enumerate(ids)}

    # --- suction -------------------------------------------------------------------
    def _make_suction(self, kind: str):
        timeout = float(self._p('service_timeout'))
        if kind == 'none':
            return None
        if kind == 'set_bool':
            client = self.create_client(SetBool, self._p('suction_service'),
                                        callback_group=self.group)
            return lambda on: self._call(client, SetBool.Request(data=on), timeout)
        if kind == 'ur_set_io':
            try:
                from ur_msgs.srv import SetIO
            except ImportError:
                raise ValueError('suction_interface ur_set_io needs ur_msgs (the UR driver '
                                 'messages), which is not installed here') from None
            client = self.create_client(SetIO, '/io_and_status_controller/set_io',
                                        callback_group=self.group)
            pin = int(self._p('suction_pin'))
            return lambda on: self._call(
                client, SetIO.Request(fun=SetIO.Request.FUN_SET_DIGITAL_OUT, pin=pin,
                                      state=1.0 if on else 0.0), timeout)
        raise ValueError(f'unknown suction_interface {kind!r}: set_bool, ur_set_io or none')

    def _call(self, client, request, timeout: float) -> str:
        """'' on success, else why not."""
        if not client.wait_for_service(timeout_sec=timeout):
            return f'suction service {client.srv_name} is not available'
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.005)
        if not future.done():
            return f'suction service {client.srv_name} did not answer in {timeout} s'
        response = future.result()
        ok = getattr(response, 'success', True)
        return '' if ok else (f'suction refused: {getattr(response, "message", "")}'
                              .strip())

    # --- state ---------------------------------------------------------------------
    def _on_joints(self, msg) -> None:
        with self.lock:
            for name, value in zip(msg.name, msg.position):
                self.joint_positions[name] = float(value)
            # velocity is optional in JointState: empty or one per name.
            for name, value in zip(msg.name, msg.velocity):
                self.joint_velocities[name] = float(value)
            self.joint_stamp = time.monotonic()
            self.joint_measured = to_seconds(msg.header.stamp)
            self.joint_count += 1
            self.new_state.notify_all()
            idle = not self.busy
        if idle:
            self._ack(msg.header.stamp)   # nothing to act on between goals

    def _on_started(self, msg: Clock) -> None:
        with self.lock:
            self.started_at = to_seconds(msg.clock)
            self.new_state.notify_all()

    def _ack(self, stamp, box_id: str = '', result=None) -> None:
        """Simulated time: tell the cell this state has been acted on (its barriers wait), and
        whether the goal for box_id ended on it (result: the goal's result, None while it
        runs). On the same topic as every acknowledgement, so the cell cannot step past the
        state before it knows."""
        if self.ack_pub is not None:
            self.ack_pub.publish(ArmLockstep(
                stamp=stamp, box_id=box_id, goal_ended=result is not None,
                goal_succeeded=bool(result is not None and result.success)))

    def measurement_age(self) -> float | None:
        """Seconds since the latest joint state was measured (its stamp), None if unstamped."""
        with self.lock:
            stamp = self.joint_measured
        if stamp <= 0:
            return None
        return self.get_clock().now().nanoseconds * 1e-9 - stamp

    def _on_scaling(self, msg) -> None:
        value = float(msg.data) / 100.0
        if math.isfinite(value) and value >= 0:
            self.speed_scaling = value

    def _joint_vector(self, values: dict[str, float]) -> np.ndarray | None:
        """values in the plan's joint order (None unless every joint is there); hold the
        lock."""
        if not all(n in values for n in self.joint_names):
            return None
        return np.array([values[n] for n in self.joint_names])

    def current_velocity(self) -> np.ndarray | None:
        with self.lock:
            return self._joint_vector(self.joint_velocities)

    def _state_since(self, stamp: float) -> np.ndarray | None:
        """The latest joint positions if they were measured at or after stamp (s), else None."""
        with self.lock:
            if self.joint_measured < stamp - 1e-9:
                return None
            return self._joint_vector(self.joint_positions)

    def current_q(self) -> np.ndarray | None:
        with self.lock:
            return self._joint_vector(self.joint_positions)

    # --- goals ---------------------------------------------------------------------
    def _on_goal(self, _goal) -> GoalResponse:
        with self.lock:
            if self.busy:
                self.get_logger().warning('goal refused: a placement is running')
                return GoalResponse.REJECT
            self.busy = True
        return GoalResponse.ACCEPT

    def _on_heightmap(self, msg) -> None:
        k = container_frame_index(msg.header.frame_id)
        if k is None or k >= self.layout.n_containers:
            return
        from bpp_arm.collision import heightmap_from_image
        try:
            heights = heightmap_from_image(bytes(msg.data), msg.height, msg.width, msg.step,
                                           bool(msg.is_bigendian), msg.encoding)
        except ValueError as exc:
            self.get_logger().warning(f'heightmap of container_{k} ignored: {exc}')
            return
        with self.lock:
            self.stacks[k] = (to_seconds(msg.header.stamp), heights)

    def _wait_stacks(self, since: float, timeout: float) -> None:
        """In simulated time, wait (up to timeout wall s) until every container's heightmap
        is stamped at or after `since` (the goal's stamp: the agent publishes the heightmaps
        it decided from with that stamp), so every run plans against the same stack."""
        topic = self._p('heightmap_topic')
        if not (self.sim_time and since > 0 and topic and self.count_publishers(topic)):
            return
        until = time.monotonic() + timeout
        while time.monotonic() < until:
            with self.lock:
                if all(self.stacks.get(k, (-1.0,))[0] >= since - 1e-9
                       for k in range(self.layout.n_containers)):
                    return
            time.sleep(0.005)
        self.get_logger().warning(f'no heightmap of every container stamped at or after '
                                  f'{since:.3f} s in {timeout} s; planning against the latest')

    def _to_base(self, stamped, what: str) -> tuple[np.ndarray, float]:
        frame = stamped.header.frame_id or 'base'
        if frame not in self.frames:
            raise PlanningError(f'{what} is in frame {frame!r}, which the arm does not '
                                f'know (known: {", ".join(sorted(self.frames))})')
        t = self.frames[frame]
        pos, o = stamped.pose.position, stamped.pose.orientation
        p = t[:3, :3] @ np.array([pos.x, pos.y, pos.z]) + t[:3, 3]
        yaw = yaw_from_quaternion(o.x, o.y, o.z, o.w) + math.atan2(t[1, 0], t[0, 0])
        return p, yaw

    def plan_goal(self, goal, q_start: np.ndarray, q_end: np.ndarray | None):
        """The plan of an ExecutePlacement goal from q_start to q_end (PlanningError if none):
        its poses in base, the transfer clearing the container the place is in and any other
        it passes over (bpp_arm.layout)."""
        if not goal.box.size.z > 0:
            raise PlanningError(f'box {goal.box.id!r} has height {goal.box.size.z}; '
                                f'it must be > 0 m')
        pick, pick_yaw = self._to_base(goal.pick_pose, 'pick_pose')
        place, place_yaw = self._to_base(goal.place_pose, 'place_pose')
        stacks = None
        if self.scene is not None:
            with self.lock:
                stacks = [self.stacks.get(k, (0.0, None))[1]
                          for k in range(self.layout.n_containers)]
            self.scene.set_stacks(stacks)
        top, obstacles = self.layout.transfer_obstacles(
            container_frame_index(goal.place_pose.header.frame_id), stacks)
        size = (goal.box.size.x, goal.box.size.y, goal.box.size.z)
        return plan_pick_and_place(
            pick, place, place_yaw, pick_yaw=pick_yaw, box_height=goal.box.size.z,
            obstacle_top_z=top, obstacles=obstacles,
            parcel_radius=0.5 * math.hypot(goal.box.size.x, goal.box.size.y),
            q_start=q_start, q_end=q_end, config=self.config, scene=self.scene,
            box_size=size, grasp_offset=(goal.grasp_offset.x, goal.grasp_offset.y))

    def _now(self) -> float:
        """The node's clock (simulated with use_sim_time), seconds."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _execute(self, handle):
        started = time.monotonic()
        self._goal_started = self._now()
        try:
            return self._run(handle, started)
        finally:
            with self.lock:
                self.busy = False

    def _finish(self, handle, success: bool, reason: str, started: float, error: float):
        # Cycle time on the node's clock: simulated seconds in simulation.
        result = ExecutePlacement.Result(success=success, reason=reason,
                                         cycle_time=max(0.0, self._now() - self._goal_started),
                                         max_tracking_error=float(error))
        if success:
            handle.succeed()
        elif handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        if not success:
            self.get_logger().error(f'placement failed: {reason}')
        else:
            self.get_logger().info(f'placement done in {result.cycle_time:.2f} s; largest '
                                   f'tracking error {error:.3f} rad (at the states\' stamps)')
        return result

    def _feedback(self, handle, phase: str, progress: float) -> None:
        handle.publish_feedback(ExecutePlacement.Feedback(phase=phase, progress=progress))

    def _phase_feedback(self, handle, plan, reported: list[str], phase: str,
                        progress: float) -> None:
        """Feedback for phase, first naming every plan phase passed since the last report.

        A monitoring tick can be slower than a short phase on a loaded machine; the client
        still sees each phase of the plan once, in order.
        """
        names = [name for name, _, _ in plan.phases]
        # 'done' comes after every phase of the plan.
        upto = names.index(phase) if phase in names else len(names)
        if len(reported) < upto or (phase in names and phase not in reported):
            total = plan.duration or 1.0
            for name, _, t_end in plan.phases[len(reported):upto]:
                self._feedback(handle, name, min(1.0, t_end / total))
                reported.append(name)
            if phase in names:
                reported.append(phase)
        self._feedback(handle, phase, progress)

    def _hold(self) -> None:
        q = self.current_q()
        if q is not None:
            msg = hold_trajectory(q, self.joint_names)
            if self.sim_time:
                # Ahead of the state acted on, as every trajectory here: the simulator starts
                # it at that instant, the same in every run.
                msg.header.stamp = time_msg(
                    max(self._now(), self.last_acted) + float(self._p('trajectory_lead')))
            self.traj_pub.publish(msg)

    def _run(self, handle, started: float):
        goal = handle.request
        self._feedback(handle, 'planning', 0.0)
        wait_until = started + float(self._p('joint_state_timeout'))
        # Simulated time: plan from a joint state at least as recent as what the goal was
        # decided from (its place pose's stamp), so the start is the same state in every run
        # (the world stands still while it waits for the goal). Wall time: the latest state.
        since = to_seconds(goal.place_pose.header.stamp) if self.sim_time else 0.0
        q0 = self._state_since(since)
        while q0 is None and time.monotonic() < wait_until:
            time.sleep(0.01)
            q0 = self._state_since(since)
        if q0 is None and since > 0:
            q0 = self.current_q()
            if q0 is not None:
                self.get_logger().warning(
                    f'no joint state stamped at or after {since:.3f} s (the goal\'s stamp) '
                    f'in {self._p("joint_state_timeout")} s; planning from the latest, '
                    f'stamped {self.joint_measured:.3f} s')
        if q0 is None:
            return self._finish(handle, False, f'no joint states for {self.joint_names} on '
                                f'{self._p("joint_states_topic")}', started, 0.0)
        q_end = q0 if self.home is None else self.home   # where every trajectory ends
        if self.scene is not None:
            self._wait_stacks(since, float(self._p('joint_state_timeout')))
        try:
            plan = self.plan_goal(goal, q0, q_end)
        except PlanningError as exc:
            return self._finish(handle, False, f'planning failed: {exc}', started, 0.0)
        contact = float(self._p('contact_tolerance'))
        worst = 0.0   # largest tracking error over the goal's trajectories
        while True:
            tracker = self._tracker(plan, contact)
            tracker.max_error = worst   # the result reports the largest over the whole goal
            msg = to_joint_trajectory(plan.trajectory, self.joint_names)
            follow = self._follow_sim if self.sim_time else self._follow_wall
            outcome = follow(handle, plan, tracker, msg, started)
            if not isinstance(outcome, TouchDown):
                return outcome
            # Touched down early and let go: the rest of the cycle from where the arm is.
            worst = max(worst, tracker.max_error)
            self.get_logger().info(
                f'{goal.box.id} touched down early in the descend (tracking error '
                f'{outcome.error:.3f} rad > contact_tolerance {contact:g} rad): released there, '
                f'retreating')
            try:
                plan = plan_retreat(outcome.q, plan.transfer_tcp_z, q_end, self.config)
            except PlanningError as exc:
                self._hold()
                result = self._finish(handle, False, f'released on touch-down, then the '
                                      f'retreat could not be planned: {exc}', started, worst)
                pending, self._unacked = self._unacked, None
                if pending is not None:   # the world waits at that state: the goal ends there
                    self._ack(time_msg(pending), goal.box.id, result)
                return result
            contact = 0.0   # the parcel is gone: from here a lag is a failure

    def _tracker(self, plan, contact: float) -> ExecutionTracker:
        settings = ExecutionSettings(
            float(self._p('tracking_tolerance')), float(self._p('settle_tolerance')),
            float(self._p('lag_window')), contact, float(self._p('touchdown_window')))
        return settings.tracker(plan, contact > 0, float(self._p('goal_timeout')) or None,
                                self.config.limits())

    def _follow_wall(self, handle, plan, tracker: ExecutionTracker, msg: JointTrajectory,
                     started: float):
        """Wall time: the trajectory starts on arrival; the states are checked at
        monitor_rate against the plan at their stamps."""
        self.traj_pub.publish(msg)
        period = 1.0 / float(self._p('monitor_rate'))
        last = time.monotonic()
        reported: list[str] = []
        while True:
            time.sleep(period)
            now = time.monotonic()
            q = self.current_q()
            stale = now - self.joint_stamp
            if q is None or stale > float(self._p('joint_state_timeout')):
                return self._stopped(handle, stale, started, tracker)
            status = tracker.update(now - last, self.speed_scaling, q,
                                    self.current_velocity(), self.measurement_age())
            last = now
            outcome = self._act(handle, plan, tracker, status, reported, started, q)
            if outcome is not None:
                return outcome

    def _follow_sim(self, handle, plan, tracker: ExecutionTracker, msg: JointTrajectory,
                    started: float):
        """Simulated time: the trajectory starts trajectory_lead ahead of now; every joint
        state is acted on at its stamp and acknowledged (the cell's barriers wait for it)."""
        # After a touch-down the world still stands at the state it was seen on (not yet
        # acknowledged): the retreat starts just after it, the same instant in every run.
        pending, self._unacked = self._unacked, None
        now = pending if pending is not None else max(self._now(), self.last_acted)
        start = now + float(self._p('trajectory_lead'))
        msg.header.stamp = time_msg(start)
        timeout = float(self._p('joint_state_timeout'))
        with self.lock:
            self.started_at = None
        self.traj_pub.publish(msg)
        if self._p('trajectory_start_topic'):
            # The simulator says when it started it (on arrival when it came after its stamp).
            with self.new_state:
                if self.new_state.wait_for(lambda: self.started_at is not None, timeout):
                    start = self.started_at
                else:
                    self.get_logger().warning(f'no start echoed on '
                                              f'{self._p("trajectory_start_topic")} in '
                                              f'{timeout:g} s; following from its stamp')
        if pending is not None:
            self._ack(time_msg(pending), handle.request.box.id)   # the world may go on now
        reported: list[str] = []
        with self.lock:
            seen = self.joint_count
        elapsed = 0.0
        while True:
            with self.new_state:
                # A wall-clock watchdog: are joint states still coming at all?
                fresh = self.new_state.wait_for(lambda: self.joint_count > seen, timeout)
                stale = time.monotonic() - self.joint_stamp
                seen = self.joint_count
                # Positions, velocities and stamp of one and the same state.
                stamp_s = self.joint_measured
                q = self._joint_vector(self.joint_positions)
                qd = self._joint_vector(self.joint_velocities)
            if not fresh:   # outside the lock: holding the arm reads the joints again
                return self._stopped(handle, stale, started, tracker)
            if q is None:
                continue
            now = max(0.0, stamp_s - start)
            self.last_acted = stamp_s
            status = tracker.update(now - elapsed, 1.0, q, qd, 0.0)
            elapsed = max(elapsed, now)
            outcome = self._act(handle, plan, tracker, status, reported, started, q)
            if isinstance(outcome, TouchDown):
                # Acknowledged once the retreat is out: the world waits here till then.
                self._unacked = stamp_s
                return outcome
            self._ack(time_msg(stamp_s), handle.request.box.id, outcome)
            if outcome is not None:
                return outcome

    def _stopped(self, handle, stale: float, started: float, tracker: ExecutionTracker):
        self._hold()
        return self._finish(handle, False, f'joint states stopped ({stale:.1f} s without '
                            f'{self._p("joint_states_topic")})', started, tracker.max_error)

    def _act(self, handle, plan, tracker: ExecutionTracker, status, reported: list[str],
             started: float, q: np.ndarray | None = None):
        """Act on one tracker status: cancel, failure, suction, feedback, done. Returns the
        goal's result when it ends, else None."""
        if handle.is_cancel_requested:
            self._hold()
            return self._finish(handle, False, 'canceled', started, tracker.max_error)
        if status.contact:
            problem = self.suction(False) if self.suction is not None else ''
            if problem:
                self._hold()
                return self._finish(handle, False, problem, started, tracker.max_error)
            self._phase_feedback(handle, plan, reported, 'release', status.progress)
            # From the state acted on (the same one in every run on simulated time).
            return TouchDown(self.current_q() if q is None else q, status.tracking_error)
        if status.failure:
            self._hold()
            return self._finish(handle, False, status.failure, started, tracker.max_error)
        if status.suction is not None and self.suction is not None:
            problem = self.suction(status.suction)
            if problem:
                self._hold()
                return self._finish(handle, False, problem, started, tracker.max_error)
        self._phase_feedback(handle, plan, reported, status.phase, status.progress)
        if status.done:
            return self._finish(handle, True, '', started, tracker.max_error)
        return None


def main(args=None) -> None:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # Threads: the goal loop blocks on suction service calls while joint states keep coming.
    spin_node(ArmNode, args, threads=4)


if __name__ == '__main__':
    main()
