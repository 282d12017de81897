"""The cell node: the PyBullet packing cell in `arm` mode, speaking the real cell's interfaces.

It steps bpp_sim.physics' Cell (arm mode: the UR10, its suction cup, the conveyor) against the
wall clock (time_scale simulated seconds per second), tracks JointTrajectory messages on the UR
driver's topic with the arm's joint servos, and is the one place that accounts for every box:
each box that arrives through the spawn service gets exactly one PlacementOutcome (placed,
rejected invalid / no fit, fell, toppled, arm failed), and PackingState carries the counts.
A spawned box rides the belt (conveyor_length m) to the pick station.

Topics (all remappable):
  publishes   /joint_states (sensor_msgs/JointState, reliable like the UR driver's broadcaster),
              /cell/container_<k>/depth/image (32FC1) and .../camera_info (sensor QoS),
              /cell/parcel_states (sensor QoS), /cell/placement_outcome (reliable),
              /cell/packing_state (reliable, latched), /clock (simulated time),
              /speed_scaling_state_broadcaster/speed_scaling (std_msgs/Float64, percent: the
              simulated seconds per wall second achieved, as the driver's speed scaling)
  subscribes  /scaled_joint_trajectory_controller/joint_trajectory, /agent/placement (the
              planned pose of each box), /agent/rejected (boxes the agent will not place)
  services    /cell/spawn_box (bpp_msgs/SpawnBox), /cell/reset (bpp_msgs/ResetCell),
              /cell/suction (std_srvs/SetBool)
"""

from __future__ import annotations

from dataclasses import replace
import math
import time

from bpp_msgs.msg import (PackingState, ParcelState, ParcelStates, Placement,
                          PlacementOutcome)
from bpp_msgs.srv import ResetCell, SpawnBox
from bpp_arm.ros_main import spin_node
import numpy as np
from rclpy.node import Node
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

EVENTS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=8, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATUS = {'placed': PlacementOutcome.PLACED, 'toppled': PlacementOutcome.TOPPLED,
          'fallen': PlacementOutcome.FELL}
COUNT_FIELDS = {PlacementOutcome.PLACED: 'placed',
                PlacementOutcome.REJECTED_NO_FIT: 'rejected_no_fit',
                PlacementOutcome.REJECTED_INVALID: 'rejected_invalid',
                PlacementOutcome.FELL: 'fell', PlacementOutcome.TOPPLED: 'toppled',
                PlacementOutcome.ARM_FAILED: 'arm_failed'}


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


class TrajectoryTracker:
    """Joint targets from the latest JointTrajectory, by joint name, against simulated time."""

    def __init__(self, joint_names: list[str]) -> None:
        self.names = list(joint_names)
        self.t = None
        self.q = None

    def load(self, msg: JointTrajectory, now: float, current: np.ndarray) -> str:
        """Take a new trajectory (replacing the current one); '' or why it was refused, with
        the UR controller's rules."""
        if sorted(msg.joint_names) != sorted(self.names):
            return f'joint_names {list(msg.joint_names)} must be exactly {self.names}'
        if not msg.points:
            return 'no points'
        order = [list(msg.joint_names).index(n) for n in self.names]
        t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                      for p in msg.points])
        if np.any(np.diff(t) <= 0):
            return 'time_from_start must increase strictly'
        if any(len(p.positions) != len(self.names) for p in msg.points):
            return 'every point needs a position for every joint'
        q = np.array([p.positions for p in msg.points])[:, order]
        if all(len(p.velocities) == len(self.names) for p in msg.points):
            qd = np.array([p.velocities for p in msg.points])[:, order]
        else:
            qd = np.gradient(q, t, axis=0) if len(t) > 1 else np.zeros_like(q)
        qd[-1] = 0.0
        start = now
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if stamp > 0:
            start = max(now, stamp)  # sim and ROS time share nothing: start now at the latest
        # Interpolate from where the arm is to the first point when it starts later than 0.
        if t[0] > 0:
            t = np.concatenate([[0.0], t])
            q = np.vstack([current, q])
            qd = np.vstack([np.zeros(len(self.names)), qd])
        self.t, self.q, self.qd = t + start, q, qd
        self.max_error, self.warned, self.reported = 0.0, False, False
        return ''

    def hold(self, q: np.ndarray, now: float) -> None:
        self.t, self.q = np.array([now]), np.asarray(q, float)[None]
        self.qd = np.zeros_like(self.q)
        self.max_error, self.warned, self.reported = 0.0, False, False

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


class CellNode(Node):
    def __init__(self) -> None:
        super().__init__('cell_node')
        d = self.declare_parameter
        d('container_size', [1.2, 0.8, 0.8], ParameterDescriptor(
            description='inner length, width, wall height of each container (m)'))
        d('n_containers', 1, ParameterDescriptor(
            description='containers in a row', integer_range=[
                IntegerRange(from_value=1, to_value=8, step=1)]))
        d('time_scale', 1.0, ParameterDescriptor(
            description='simulated seconds per wall second the cell aims for',
            floating_point_range=[FloatingPointRange(from_value=0.05, to_value=20.0)]))
        d('control_rate', 100.0, ParameterDescriptor(
            description='Hz of the stepping loop (physics runs at its own 240 Hz inside)',
            floating_point_range=[FloatingPointRange(from_value=5.0, to_value=500.0)]))
        d('joint_state_rate', 100.0, ParameterDescriptor(
            description='Hz of /joint_states',
            floating_point_range=[FloatingPointRange(from_value=1.0, to_value=500.0)]))
        d('depth_rate', 6.0, ParameterDescriptor(
            description='Hz of each container\'s depth image and camera_info',
            floating_point_range=[FloatingPointRange(from_value=0.1, to_value=60.0)]))
        d('parcel_state_rate', 10.0, ParameterDescriptor(
            description='Hz of /cell/parcel_states',
            floating_point_range=[FloatingPointRange(from_value=0.5, to_value=100.0)]))
        d('camera_width', 320, ParameterDescriptor(
            description='depth image width (px)',
            integer_range=[IntegerRange(from_value=16, to_value=1920, step=1)]))
        d('camera_height', 240, ParameterDescriptor(
            description='depth image height (px)',
            integer_range=[IntegerRange(from_value=16, to_value=1080, step=1)]))
        d('settle_timeout', 3.0, ParameterDescriptor(
            description='simulated seconds a released box may take to come to rest',
            floating_point_range=[FloatingPointRange(from_value=0.2, to_value=30.0)]))
        d('suction_reach', 0.04, ParameterDescriptor(
            description='how far (m) the cup face may be from a box top to grip it',
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=0.2)]))
        d('conveyor_length', 0.6, ParameterDescriptor(
            description='metres of belt a spawned box rides to the pick station',
            floating_point_range=[FloatingPointRange(from_value=0.05, to_value=10.0)]))
        d('conveyor_speed', 0.3, ParameterDescriptor(
            description='belt speed (m/s)',
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=5.0)]))
        d('arm_collisions', False, ParameterDescriptor(
            description='let the UR10\'s links collide with the containers and parcels; off '
                        'by default because the arm planner has no collision model of the '
                        'arm (the held parcel always collides)'))
        d('seed', 0, ParameterDescriptor(description='seed of the camera noise stream'))
        self._p = lambda name: self.get_parameter(name).value
        self.time_scale = float(self._p('time_scale'))
        self.settle_timeout = float(self._p('settle_timeout'))
        self.container_size = tuple(float(v) for v in self._p('container_size'))
        self._build_cell(int(self._p('seed')))

        self.joint_pub = self.create_publisher(JointState, '/joint_states', 10)
        self.clock_pub = self.create_publisher(Clock, '/clock', 10)
        # As the UR driver: the share (percent) of nominal speed trajectories run at; here the
        # simulated seconds per wall second actually achieved.
        self.scaling_pub = self.create_publisher(
            Float64, '/speed_scaling_state_broadcaster/speed_scaling', 10)
        self._rate_window = (time.monotonic(), 0.0)
        self.parcels_pub = self.create_publisher(ParcelStates, '/cell/parcel_states',
                                                 qos_profile_sensor_data)
        self.outcome_pub = self.create_publisher(PlacementOutcome, '/cell/placement_outcome',
                                                 EVENTS_QOS)
        self.state_pub = self.create_publisher(PackingState, '/cell/packing_state',
                                               LATCHED_QOS)
        self.depth_pubs, self.info_pubs = [], []
        for k in range(len(self.cell.containers)):
            base = f'/cell/container_{k}/depth'
            self.depth_pubs.append(self.create_publisher(Image, f'{base}/image',
                                                         qos_profile_sensor_data))
            self.info_pubs.append(self.create_publisher(CameraInfo, f'{base}/camera_info',
                                                        qos_profile_sensor_data))
        self.create_subscription(JointTrajectory,
                                 '/scaled_joint_trajectory_controller/joint_trajectory',
                                 self._on_trajectory, 10)
        self.create_subscription(Placement, '/agent/placement', self._on_placement, EVENTS_QOS)
        self.create_subscription(PlacementOutcome, '/agent/rejected', self._on_rejected,
                                 EVENTS_QOS)
        self.create_service(SpawnBox, '/cell/spawn_box', self._on_spawn)
        self.create_service(ResetCell, '/cell/reset', self._on_reset)
        self.create_service(SetBool, '/cell/suction', self._on_suction)

        self.wall0 = time.monotonic()
        self.sim0 = self.cell.world.sim_time
        self.step_cpu = 0.0       # CPU seconds spent stepping (for the headroom figure)
        self.publish_cpu = 0.0
        self._due = {'joints': 0.0, 'depth': 0.0, 'parcels': 0.0, 'state': 0.0}
        self.create_timer(1.0 / float(self._p('control_rate')), self._tick)
        self.create_timer(10.0, self._report)
        self.get_logger().info(f'cell ready: {len(self.cell.containers)} container(s) '
                               f'{list(self.container_size)} m, time scale {self.time_scale}')

    # -- world -------------------------------------------------------------------------------

    def _build_cell(self, seed: int) -> None:
        from bpp_sim.physics.camera import CameraParams
        from bpp_sim.physics.cell import Cell, CellConfig
        from bpp_sim.physics.containers import ContainerGeometry
        from bpp_sim.physics.conveyor import ConveyorParams
        from bpp_sim.physics.robot import ready_q

        length, width, height = self.container_size
        cfg = CellConfig(n_containers=int(self._p('n_containers')),
                         container=ContainerGeometry(length=length, width=width,
                                                     height=height),
                         camera=CameraParams(width=int(self._p('camera_width')),
                                             height=int(self._p('camera_height'))),
                         with_arm=True, arm_collisions=bool(self._p('arm_collisions')),
                         suction_reach=float(self._p('suction_reach')),
                         conveyor=ConveyorParams(length=float(self._p('conveyor_length')),
                                                 speed=float(self._p('conveyor_speed'))))
        self.cell = Cell(cfg)
        self.renderer = DepthRenderer(self.cell, seed)
        self.depth_skipped = 0
        self.tracker = TrajectoryTracker(self.cell.arm_joint_names)
        self.tracker.hold(ready_q(), self.cell.world.sim_time)
        self.station_box: str | None = None   # at (or on its way to) the pick station
        self.settling: dict[str, float] = {}  # released box -> sim time of release
        self.planned: dict[str, Placement] = {}
        self.done: set[str] = set()
        self.known: set[str] = set()
        self.counts = {name: 0 for name in COUNT_FIELDS.values()}
        self.arrived = 0

    def _sim_now(self) -> float:
        return self.cell.world.sim_time

    def _tick(self) -> None:
        world = self.cell.world
        dt = world.params.time_step
        sim_due = self.sim0 + (time.monotonic() - self.wall0) * self.time_scale
        # At most 0.25 s of simulation per tick: a slow machine falls behind real time (the
        # speed scaling says so) instead of stalling.
        n = min(int((sim_due - world.sim_time) / dt), int(0.25 / dt))
        target = None
        started = time.process_time()
        for _ in range(max(n, 0)):
            target = self.tracker.target(world.sim_time)
            if target is not None:
                self.cell.set_joint_targets(*target)
            self.cell.step(dt)
        if target is not None:
            self._track_error(target[0])
        self.step_cpu += time.process_time() - started
        if n > 0:
            self._check_station()
            self._check_settling()
        self._collect_depth()
        now = time.monotonic()
        for key, rate in (('joints', 'joint_state_rate'), ('depth', 'depth_rate'),
                          ('parcels', 'parcel_state_rate')):
            if now >= self._due[key]:
                # Keep the average rate: the next one is due a period after this one was.
                self._due[key] = max(self._due[key] + 1.0 / float(self._p(rate)), now - 0.05)
                getattr(self, f'_publish_{key}')()
        if now >= self._due['state']:
            self._due['state'] = now + 1.0
            self._publish_state()

    def _track_error(self, target: np.ndarray) -> None:
        """Largest joint error of the trajectory in progress, logged when it ends."""
        _, actual, _ = self.cell.joint_states()
        err = float(np.abs(actual - target).max())
        tracker = self.tracker
        tracker.max_error = max(tracker.max_error, err)
        if tracker.max_error > 0.1 and not tracker.warned:
            tracker.warned = True
            self.get_logger().warning(
                f'arm lags its trajectory by {err:.2f} rad (joints '
                f'{np.round(actual, 2).tolist()}, target {np.round(target, 2).tolist()}); '
                f'contacts: {self._arm_contacts()}')
        if tracker.t is not None and len(tracker.t) > 1 and self._sim_now() > tracker.t[-1] \
                and not tracker.reported:
            tracker.reported = True
            self.get_logger().info(f'trajectory done: largest tracking error '
                                   f'{tracker.max_error:.3f} rad')

    def _arm_contacts(self) -> list[str]:
        names = {r.body: i for i, r in self.cell.parcels.items()}
        names.update({b: i for i, (_, b) in self.cell.on_conveyor.items()})
        names.update({b: 'container' for b in self.cell.container_bodies})
        return self.cell.arm.contacts(names)

    def _report(self) -> None:
        wall = time.monotonic() - self.wall0
        sim = self.cell.world.sim_time - self.sim0
        self.get_logger().info(
            f'sim {sim:.1f} s in {wall:.1f} s wall: real time factor {sim / max(wall, 1e-9):.2f}'
            f'; stepping used {self.step_cpu:.1f} s CPU ({sim / max(self.step_cpu, 1e-9):.1f}x '
            f'real time capacity); depth images skipped (renderer busy): {self.depth_skipped}')

    # -- publishing --------------------------------------------------------------------------

    def _publish_joints(self) -> None:
        names, q, qd = self.cell.joint_states()
        msg = JointState(name=names)
        # Stamped with the ROS clock (wall time, as the trajectories' start): the arm node
        # compares each state with its plan at this stamp.
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.position, msg.velocity = [float(v) for v in q], [float(v) for v in qd]
        self.joint_pub.publish(msg)
        clock = Clock()
        sim = self.cell.world.sim_time
        wall = time.monotonic()
        wall0, sim0 = self._rate_window
        if wall - wall0 >= 0.5:
            self.scaling_pub.publish(Float64(data=100.0 * (sim - sim0) / (wall - wall0)))
            self._rate_window = (wall, sim)
        clock.clock.sec = int(sim)
        clock.clock.nanosec = int((sim - int(sim)) * 1e9)
        self.clock_pub.publish(clock)

    def _publish_depth(self) -> None:
        """Snapshot the world for the render process (the images follow in _collect_depth)."""
        if self.renderer.busy():
            self.depth_skipped += 1
            return
        self.renderer.request(self.get_clock().now().to_msg())

    def _collect_depth(self) -> None:
        from bpp_sim.ros_conversions import camera_info_msg, depth_to_image_msg

        done = self.renderer.poll()
        if done is None:
            return
        stamp, images = done
        started = time.process_time()
        for k, depth in enumerate(images):
            info = self.cell.camera_info(k)
            frame = info['frame_id']
            self.depth_pubs[k].publish(depth_to_image_msg(depth, stamp, frame))
            self.info_pubs[k].publish(camera_info_msg(info['k'], info['width'],
                                                      info['height'], stamp, frame,
                                                      p=info['p']))
        self.publish_cpu += time.process_time() - started

    def _publish_parcels(self) -> None:
        from bpp_sim.ros_conversions import pose_msg

        msg = ParcelStates()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = 'world'
        ids, pos, quat = self.cell.box_poses(conveyor=True)
        for i, box_id in enumerate(ids):
            state = ParcelState(box_id=box_id, state=self._parcel_state(box_id))
            state.pose = pose_msg(pos[i], quat[i])
            msg.parcels.append(state)
        self.parcels_pub.publish(msg)

    def _parcel_state(self, box_id: str) -> int:
        if self.cell.held == box_id:
            return ParcelState.GRASPED
        if box_id in self.cell.on_conveyor:
            return ParcelState.AT_PICK_STATION if self.cell.at_pick_station() == box_id \
                else ParcelState.ON_CONVEYOR
        rec = self.cell.parcels[box_id]
        return ParcelState.FALLEN if rec.container < 0 else ParcelState.IN_CONTAINER

    def _publish_state(self) -> None:
        for k, geom in enumerate(self.cell.containers):
            msg = PackingState(container_id=k, arrived=self.arrived, **self.counts)
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = f'container_{k}'
            parcels = self.cell.parcels
            inside = [i for i in self.done if i in parcels and parcels[i].container == k]
            msg.boxes_placed = len(inside)
            volume = geom.length * geom.width * geom.height
            msg.utilization = self.cell.inside_volume(k) / volume if inside else 0.0
            self.state_pub.publish(msg)

    def _outcome(self, box_id: str, status: int, reason: str = '', container: int = 0,
                 settled: dict | None = None) -> None:
        from bpp_sim.ros_conversions import pose_msg

        if box_id in self.done:
            return
        self.done.add(box_id)
        self.counts[COUNT_FIELDS[status]] += 1
        msg = PlacementOutcome(box_id=box_id, container_id=max(container, 0), status=status,
                               reason=reason)
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = f'container_{max(container, 0)}'
        plan = self.planned.get(box_id)
        if plan is not None:
            msg.planned_pose = plan.pose
        if settled is not None:
            msg.settled_pose = pose_msg(settled['centre'], settled['quat'])
            msg.displacement = float(settled['displacement'])
            msg.tilt = float(settled['tilt'])
        text = f'{box_id}: {COUNT_FIELDS[status]}' + (f' ({reason})' if reason else '')
        if status == PlacementOutcome.PLACED:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self.outcome_pub.publish(msg)
        self._publish_state()

    # -- parcels -----------------------------------------------------------------------------

    def _on_spawn(self, request: SpawnBox.Request, response: SpawnBox.Response):
        box = request.box
        if box.id and box.id == self.station_box:
            # A repeated request (its first answer was lost).
            response.success, response.status = True, SpawnBox.Response.ACCEPTED
            return response
        size = (box.size.x, box.size.y, box.size.z)
        reason = check_box(box.id, size, box.mass, self.container_size, self.known)
        if reason:
            box_id = box.id or f'invalid-{self.arrived}'
            self.known.add(box_id)
            self.arrived += 1
            self._outcome(box_id, PlacementOutcome.REJECTED_INVALID, reason)
            response.success, response.reason = False, reason
            response.status = SpawnBox.Response.REJECTED_INVALID
            return response
        if self.station_box is not None:
            response.success = False
            response.reason = f'station busy: {self.station_box} waits to be picked'
            response.status = SpawnBox.Response.BUSY
            return response
        from bpp_sim.physics.parcels import ParcelSpec

        self.known.add(box.id)
        self.arrived += 1
        self.cell.spawn_at_pick(ParcelSpec.from_size(box.id, size, box.mass or None),
                                ride=True)
        self.station_box = box.id
        response.success, response.status = True, SpawnBox.Response.ACCEPTED
        return response

    def _on_placement(self, msg: Placement) -> None:
        self.planned[msg.box_id] = msg

    def _on_rejected(self, msg: PlacementOutcome) -> None:
        """The agent will not place this box: take it out of the cell and account for it."""
        if msg.box_id in self.done or not (msg.box_id in self.cell.parcels
                                           or msg.box_id in self.cell.on_conveyor):
            return
        self.settling.pop(msg.box_id, None)
        self.cell.remove_parcel(msg.box_id)
        if self.station_box == msg.box_id:
            self.station_box = None
        status = msg.status if msg.status in COUNT_FIELDS else PlacementOutcome.ARM_FAILED
        self._outcome(msg.box_id, status, msg.reason or 'rejected by the agent')

    def _check_station(self) -> None:
        box = self.station_box
        if box is not None and self.cell.held == box:
            self.station_box = None

    def _on_suction(self, request: SetBool.Request, response: SetBool.Response):
        cup, _ = self.cell.arm.tcp_pose()
        self.get_logger().info(f'suction {"on" if request.data else "off"} with the cup at '
                               f'{np.round(cup, 3).tolist()} (world)')
        if request.data:
            box_id = self.cell.set_suction(True)
            response.success = box_id is not None
            response.message = f'holding {box_id}' if box_id else 'no box top at the cup'
            return response
        released = self.cell.set_suction(False)
        if released is not None:
            self._released(released)
        response.success, response.message = True, f'released {released or "nothing"}'
        return response

    def _released(self, box_id: str) -> None:
        """A box let go: it belongs to its planned container (or where it is) and settles."""
        from bpp_sim.ros_conversions import pose_to_arrays

        plan = self.planned.get(box_id)
        _, pos, quat = self.cell.box_poses([box_id])
        if plan is not None and 0 <= plan.container_id < len(self.cell.containers):
            container = int(plan.container_id)
            centre, planned_quat = pose_to_arrays(plan.pose)
        else:
            container = self._container_under(pos[0])
            centre = self.cell.containers[container].to_container(pos[0])
            planned_quat = quat[0]
        if box_id in self.cell.on_conveyor:
            self.cell.file_parcel(box_id, container, centre, planned_quat)
        else:  # picked again from where it lay: it belongs where it is let go now
            rec = self.cell.parcels[box_id]
            rec.container, rec.planned_centre, rec.planned_quat = container, centre, planned_quat
            rec.released_centre = self.cell.containers[container].to_container(pos[0])
            rec.released_quat = quat[0]
        self.settling[box_id] = self._sim_now()

    def _container_under(self, point_world: np.ndarray) -> int:
        for k, geom in enumerate(self.cell.containers):
            if geom.inside(geom.to_container(point_world)[None])[0]:
                return k
        return 0

    def _check_settling(self) -> None:
        if not self.settling:
            return
        now = self._sim_now()
        ids = list(self.settling)
        at_rest = self.cell.resting(ids)
        outcomes = None
        for n, box_id in enumerate(ids):
            age = now - self.settling[box_id]
            resting = bool(at_rest[n])
            if not (age > 0.15 and resting) and age < self.settle_timeout:
                continue
            outcomes = outcomes or self.cell.outcomes()
            o = outcomes[box_id]
            del self.settling[box_id]
            reason = '' if o['status'] == 'placed' else (
                f'{o["status"]} after release: tilt {math.degrees(o["tilt"]):.0f} deg, '
                f'{o["displacement"] * 100:.1f} cm from the plan')
            if not resting:
                reason = (reason + '; ' if reason else '') + \
                    f'still moving after {self.settle_timeout:.1f} s'
            if o['status'] == 'fallen':
                self.cell.parcels[box_id].container = -1
            self._outcome(box_id, STATUS[o['status']], reason, o['container'], o)

    def _on_reset(self, request: ResetCell.Request, response: ResetCell.Response):
        pending = [i for i in self.known if i not in self.done]
        self.renderer.close()
        self.cell.close()
        self._build_cell(int(request.seed) or int(self._p('seed')))
        self.wall0, self.sim0 = time.monotonic(), self.cell.world.sim_time
        self._publish_state()
        response.success = True
        response.message = (f'cell reset; {len(pending)} box(es) without an outcome were '
                            f'cleared: {", ".join(sorted(pending))}' if pending else 'cell reset')
        self.get_logger().info(response.message)
        return response

    def _on_trajectory(self, msg: JointTrajectory, info: dict) -> None:
        # The real controller starts a trajectory on arrival, a millisecond after it was sent;
        # this loop may have been busy: start it as of when it was published.
        delay = max(0.0, time.time() - info['source_timestamp'] * 1e-9) \
            if info.get('source_timestamp') else 0.0
        _, q, _ = self.cell.joint_states()
        why = self.tracker.load(msg, self._sim_now() - min(delay, 0.5) * self.time_scale, q)
        if why:
            self.get_logger().error(f'trajectory refused: {why}')

    def destroy_node(self) -> None:
        self._report()
        self.renderer.close()
        self.cell.close()
        super().destroy_node()


def _render_worker(conn, cell_config, urdf: str, arm_base: tuple[list, list],
                   seed: int) -> None:
    """The depth cameras in a process of their own: a mirror of the cell's world (containers,
    parcels, the arm) posed from each snapshot, so a render never stalls the control loop."""
    import pybullet as pb

    from bpp_sim.physics.cell import Cell
    from bpp_sim.physics.parcels import ParcelSpec, spawn_parcel

    # Containers and cameras only: the arm is drawn from its collision meshes (see
    # robot.collision_visual_urdf), the conveyor is out of the cameras' view.
    cell = Cell(replace(cell_config, with_arm=False))
    c = cell.world.client
    arm = pb.loadURDF(urdf, *arm_base, useFixedBase=True, physicsClientId=c)
    joints = {pb.getJointInfo(arm, j, physicsClientId=c)[1].decode(): j
              for j in range(pb.getNumJoints(arm, physicsClientId=c))}
    rng = np.random.default_rng(seed or None)
    bodies: dict[str, int] = {}
    while True:
        request = conn.recv()
        if request is None:
            break
        parcels, arm_q = request
        for box_id in set(bodies) - set(parcels):
            pb.removeBody(bodies.pop(box_id), physicsClientId=c)
        for box_id, (size, pos, quat) in parcels.items():
            if box_id not in bodies:
                spec = ParcelSpec.from_size(box_id, size, 1.0)
                bodies[box_id] = spawn_parcel(cell.world, spec, pos, quat)
            pb.resetBasePositionAndOrientation(bodies[box_id], pos, quat, physicsClientId=c)
        for name, q in arm_q.items():
            pb.resetJointState(arm, joints[name], q, physicsClientId=c)
        images = [cell.render_depth(k, rng=rng)[0] for k in range(len(cell.containers))]
        conn.send(images)
    cell.close()


class DepthRenderer:
    """Asks the render process for the depth images of a snapshot; picks them up when ready."""

    def __init__(self, cell, seed: int) -> None:
        import multiprocessing as mp

        from bpp_sim.physics.robot import collision_visual_urdf

        self.cell = cell
        arm = cell.arm
        ctx = mp.get_context('spawn')  # no fork of a process that runs DDS threads
        self.conn, child = ctx.Pipe()
        base = ([float(v) for v in arm.base_position], [float(v) for v in arm.base_quat])
        self.process = ctx.Process(
            target=_render_worker, daemon=True,
            args=(child, cell.config, collision_visual_urdf(arm.urdf_path), base, seed))
        self.process.start()
        self.pending = None   # stamp of the snapshot being rendered

    def busy(self) -> bool:
        return self.pending is not None

    def request(self, stamp) -> None:
        ids, pos, quat = self.cell.box_poses(conveyor=True)
        parcels = {i: (tuple(self.cell.spec(i).size), pos[n].tolist(), quat[n].tolist())
                   for n, i in enumerate(ids)}
        names, q, _ = self.cell.joint_states()
        self.conn.send((parcels, dict(zip(names, q.tolist()))))
        self.pending = stamp

    def poll(self):
        """(stamp, [depth per container]) once the pending render is done, else None."""
        if self.pending is None:
            return None
        if not self.process.is_alive():
            raise RuntimeError(f'the depth render process died (exit code '
                               f'{self.process.exitcode})')
        if not self.conn.poll():
            return None
        images, stamp = self.conn.recv(), self.pending
        self.pending = None
        return stamp, images

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=3.0)
        if self.process.is_alive():
            self.process.terminate()


def main(args: list[str] | None = None) -> None:
    spin_node(CellNode, args)


if __name__ == '__main__':
    main()
