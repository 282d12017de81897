"""The cell node: the PyBullet packing cell in `arm` mode, speaking the real cell's interfaces.

A thin wrapper: what happens in the world is bpp_sim.cell_runtime's CellRuntime (no ROS); this
node turns messages into its calls and publishes what it says, when it says.

It owns the graph's clock. It steps bpp_sim.physics' Cell (arm mode: the UR10, its suction cup,
the conveyor) in one of three time modes (bpp_sim.sim_time: a number of simulated seconds per
wall second, `max`, or `sync`), publishes the simulated time on /clock, and stamps everything
it publishes with it; the other nodes run with use_sim_time. It tracks JointTrajectory messages
on the UR driver's topic with the arm's joint servos against simulated time, and is the one
place that accounts for every box: each box that arrives through the spawn service gets exactly
one PlacementOutcome (placed, rejected invalid / no fit, fell, toppled, arm failed), and
PackingState carries the counts. A spawned box rides the belt (conveyor_length m) to the pick
station.

Depth: the image the agent decides from is rendered once per parcel, when the parcel waits at
the pick station, the arm stands still out of the camera's view and nothing settles; other
images go out at depth_rate (simulated Hz, 0: none).

Topics (all remappable):
  publishes   /clock (simulated time), /joint_states (sensor_msgs/JointState, reliable like
              the UR driver's broadcaster), /cell/container_<k>/depth/image (32FC1) and
              .../camera_info (reliable, the newest two), /cell/parcel_states (sensor QoS),
              /cell/placement_outcome (reliable), /cell/packing_state (reliable, latched),
              /speed_scaling_state_broadcaster/speed_scaling (std_msgs/Float64: 100 %, the
              simulated controller runs at nominal speed in simulated time), /diagnostics
              (the time mode and the real-time factor achieved),
              /cell/trajectory_start (rosgraph_msgs/Clock: when each trajectory started),
              /cell/container_change (bpp_msgs/ContainerChange, reliable, latched: every
              container closed and replaced)
  subscribes  /scaled_joint_trajectory_controller/joint_trajectory, /agent/placement (the
              planned pose of each box), /agent/rejected (boxes the agent will not place),
              /conveyor/queue (sync mode waits for the feed), /arm/processed_time (the arm
              node's acknowledgement of the joint states it has acted on, for the barriers, and
              of a goal's end)
  services    /cell/spawn_box (bpp_msgs/SpawnBox), /cell/reset (bpp_msgs/ResetCell),
              /cell/suction (std_srvs/SetBool), /cell/change_container
              (bpp_msgs/ChangeContainer: close the container in a slot, an empty one in its
              place; refused while the arm holds a parcel for it or is over it)
"""

from __future__ import annotations

import time

from bpp_msgs.msg import (ArmLockstep, BoxQueue, ContainerChange, PackingState, ParcelState,
                          ParcelStates, Placement, PlacementOutcome)
from bpp_msgs.srv import ChangeContainer, ResetCell, SpawnBox
from bpp_arm.ros_main import spin_node
from bpp_arm.ros_time import time_msg, to_seconds
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RclpyClock, ClockType
from rclpy.node import Node
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from bpp_sim.cell_runtime import CellRuntime, CellRuntimeParams, Outcome, Plan, STATUSES
from bpp_sim.physics.cell import JOINT_STATE_PERIOD
from bpp_sim.sim_time import TimeMode

EVENTS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(depth=8, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
QUEUE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
CHANGES_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Depth as the RealSense and Zivid drivers publish it by default: reliable, the newest few. A
# 300 KB image sent best effort is lost whole when one fragment is, and on a busy machine the
# one image a waiting world renders for a decision was lost for a minute; best-effort
# subscribers (recorders, viewers) still match.
DEPTH_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
# Wall seconds between re-sends of the decision images while the world waits.
DECISION_REPUBLISH = 1.0
STATUS_CODES = {name: code for code, name in enumerate(STATUSES)}
PARCEL_STATES = {'on_conveyor': ParcelState.ON_CONVEYOR,
                 'at_pick_station': ParcelState.AT_PICK_STATION,
                 'grasped': ParcelState.GRASPED, 'in_container': ParcelState.IN_CONTAINER,
                 'fallen': ParcelState.FALLEN}


class CellNode(Node):
    def __init__(self) -> None:
        super().__init__('cell_node')
        d = self.declare_parameter
        d('container_size', [1.2, 0.8, 0.8], ParameterDescriptor(
            description='inner length, width, wall height of each container (m)'))
        d('n_containers', 1, ParameterDescriptor(
            description='containers in the UR10\'s reach, each with its own camera '
                        '(bpp_arm.layout: 1 or 2 of the default size; 3 of smaller ones)',
            integer_range=[IntegerRange(from_value=1, to_value=3, step=1)]))
        d('time_scale', 'sync', ParameterDescriptor(
            description='time mode: a number of simulated seconds per wall second (1.0 is '
                        'real time), max (as fast as the CPU allows) or sync (max, and the '
                        'world waits for the graph: decisions, goals, the next parcel)',
            dynamic_typing=True))
        d('control_rate', 100.0, ParameterDescriptor(
            description='Hz (wall) of the stepping loop in scaled mode; max and sync step '
                        'continuously',
            floating_point_range=[FloatingPointRange(from_value=5.0, to_value=500.0)]))
        d('clock_rate', 20.0, ParameterDescriptor(
            description='simulated Hz of /clock (every node with use_sim_time wakes for each; '
                        'joint states and outcomes carry their own stamps)',
            floating_point_range=[FloatingPointRange(from_value=1.0, to_value=1000.0)]))
        d('joint_state_rate', 1.0 / JOINT_STATE_PERIOD, ParameterDescriptor(
            description='simulated Hz of /joint_states',
            floating_point_range=[FloatingPointRange(from_value=1.0, to_value=500.0)]))
        d('depth_rate', 0.0, ParameterDescriptor(
            description='simulated Hz of each container\'s depth images besides the one per '
                        'parcel the agent decides from (0: none)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=60.0)]))
        d('decision_delay', 0.5, ParameterDescriptor(
            description='simulated seconds after the latest outcome before the decision image '
                        'is rendered (above the agent\'s settle_margin)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=10.0)]))
        d('lockstep_topic', '/arm/processed_time', ParameterDescriptor(
            description='where the arm node acknowledges the joint states it acted on; the '
                        'world waits at each trajectory barrier (a dwell\'s start) for it. '
                        'Empty: no barriers'))
        d('trajectory_start_topic', '/cell/trajectory_start', ParameterDescriptor(
            description='where the simulated time each trajectory started at is echoed (a '
                        'late one starts on arrival, not at its stamp); the arm node follows '
                        'it from there'))
        d('lockstep_timeout', 5.0, ParameterDescriptor(
            description='wall seconds a barrier or a sync wait for the feed may last before '
                        'the world goes on with a warning (a watchdog: is the peer alive?)',
            floating_point_range=[FloatingPointRange(from_value=0.1, to_value=600.0)]))
        d('parcel_state_rate', 10.0, ParameterDescriptor(
            description='simulated Hz of /cell/parcel_states',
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
        d('arm_collisions', True, ParameterDescriptor(
            description='the UR10\'s links collide with the containers, the parcels, the '
                        'conveyor and the pedestal (every contact counted per placement and '
                        'in arm_contacts); false makes them ghosts, for experiments only: it '
                        'hides what a real arm would hit (the held parcel always collides)'))
        # Fault injection (bpp faults, tests): set at run time with set_parameters.
        d('fault_depth_silent', 0.0, ParameterDescriptor(
            description='fault: no depth image goes out for this many wall seconds from now'))
        d('fault_depth_corruption', 0.0, ParameterDescriptor(
            description='fault: this share of every depth image\'s pixels invalid (half NaN, '
                        'half 0) and one dead row, from now on (0: off)'))
        d('fault_drop_held', -1.0, ParameterDescriptor(
            description='fault: the suction lets go this many simulated seconds after the '
                        'next grasp (< 0: off; once)'))
        d('fault_release_push', 0.0, ParameterDescriptor(
            description='fault: the next released parcel slides off at this speed (m/s, along '
                        'world x; once)'))
        d('fault_joint_states_silent', 0.0, ParameterDescriptor(
            description='fault: no joint states for this many wall seconds, from 1 simulated '
                        'second into the next trajectory (once)'))
        d('input_trace', '', ParameterDescriptor(
            description='file to write every input the world received (spawns, placements, '
                        'trajectories, suction, rejections, failed goals) to, one JSON line '
                        'each with its simulated time (bpp_sim.input_trace; empty: none)'))
        d('change_duration', 10.0, ParameterDescriptor(
            description='simulated seconds a container change takes (the full container out, '
                        'an empty one in; the arm waits)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=600.0)]))
        d('seed', 0, ParameterDescriptor(
            description='seed of the camera noise (each image\'s noise is drawn from it and '
                        'its stamp)'))
        self._p = lambda name: self.get_parameter(name).value
        mode = TimeMode.parse(self._p('time_scale'))
        rates = {key: float(self._p(name)) for key, name in (
            ('clock', 'clock_rate'), ('joints', 'joint_state_rate'),
            ('parcels', 'parcel_state_rate'), ('depth', 'depth_rate'))}
        params = CellRuntimeParams(
            container_size=tuple(float(v) for v in self._p('container_size')),
            n_containers=int(self._p('n_containers')), time_mode=mode, rates=rates,
            decision_delay=float(self._p('decision_delay')),
            lockstep_timeout=float(self._p('lockstep_timeout')),
            settle_timeout=float(self._p('settle_timeout')),
            camera_width=int(self._p('camera_width')),
            camera_height=int(self._p('camera_height')),
            suction_reach=float(self._p('suction_reach')),
            conveyor_length=float(self._p('conveyor_length')),
            conveyor_speed=float(self._p('conveyor_speed')),
            arm_collisions=bool(self._p('arm_collisions')),
            change_duration=float(self._p('change_duration')), seed=int(self._p('seed')),
            input_trace=str(self._p('input_trace')))
        self.lockstep_topic = str(self._p('lockstep_topic'))
        self.runtime = CellRuntime(
            params, self, self.get_logger(),
            feed_connected=lambda: self.count_publishers('/conveyor/queue') > 0,
            lockstep_connected=lambda: bool(self.lockstep_topic)
            and self.count_publishers(self.lockstep_topic) > 0)

        self.joint_pub = self.create_publisher(JointState, '/joint_states', 10)
        self.clock_pub = self.create_publisher(Clock, '/clock', 10)
        # As the UR driver: the share (percent) of nominal speed trajectories run at. The
        # simulated controller runs at nominal speed in simulated time: always 100.
        self.scaling_pub = self.create_publisher(
            Float64, '/speed_scaling_state_broadcaster/speed_scaling', 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.start_pub = self.create_publisher(
            Clock, str(self._p('trajectory_start_topic')),
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.parcels_pub = self.create_publisher(ParcelStates, '/cell/parcel_states',
                                                 qos_profile_sensor_data)
        self.outcome_pub = self.create_publisher(PlacementOutcome, '/cell/placement_outcome',
                                                 EVENTS_QOS)
        self.state_pub = self.create_publisher(PackingState, '/cell/packing_state',
                                               LATCHED_QOS)
        # Every change of the episode, for a recorder that joins late.
        self.change_pub = self.create_publisher(ContainerChange, '/cell/container_change',
                                                CHANGES_QOS)
        self.depth_pubs, self.info_pubs = [], []
        for k in range(params.n_containers):
            base = f'/cell/container_{k}/depth'
            self.depth_pubs.append(self.create_publisher(Image, f'{base}/image', DEPTH_QOS))
            self.info_pubs.append(self.create_publisher(CameraInfo, f'{base}/camera_info',
                                                        DEPTH_QOS))
        self.decision_msgs: list[tuple[Image, CameraInfo]] = []
        self._wall_due = {'decision': 0.0, 'state': 0.0, 'scaling': 0.0}
        self.create_subscription(JointTrajectory,
                                 '/scaled_joint_trajectory_controller/joint_trajectory',
                                 self._on_trajectory, 10)
        self.create_subscription(Placement, '/agent/placement', self._on_placement, EVENTS_QOS)
        self.create_subscription(PlacementOutcome, '/agent/rejected', self._on_rejected,
                                 EVENTS_QOS)
        self.create_subscription(BoxQueue, '/conveyor/queue', self._on_queue, QUEUE_QOS)
        if self.lockstep_topic:
            self.create_subscription(ArmLockstep, self.lockstep_topic, self._on_ack,
                                     QoSProfile(depth=10,
                                                reliability=ReliabilityPolicy.RELIABLE))
        self.create_service(SpawnBox, '/cell/spawn_box', self._on_spawn)
        self.create_service(ResetCell, '/cell/reset', self._on_reset)
        self.create_service(SetBool, '/cell/suction', self._on_suction)
        self.create_service(ChangeContainer, '/cell/change_container', self._on_change)
        self.publish_cpu = 0.0
        self.add_on_set_parameters_callback(self._on_fault_params)
        # The stepping loop runs on the steady clock: it is what makes simulated time.
        steady = RclpyClock(clock_type=ClockType.STEADY_TIME)
        period = 0.002 if mode.free_running else 1.0 / float(self._p('control_rate'))
        self.create_timer(period, self._tick, clock=steady)
        self.create_timer(10.0, lambda: self.get_logger().info(self.runtime.report()),
                          clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.get_logger().info(f'cell ready: {params.n_containers} container(s) '
                               f'{list(params.container_size)} m, time mode {mode}')

    def _stamp(self) -> Time:
        return time_msg(self.runtime.sim_time)

    # -- the loop ----------------------------------------------------------------------------

    def _tick(self) -> None:
        self.runtime.tick()
        self._collect_depth()
        wall = time.monotonic()
        if wall >= self._wall_due['state']:
            self._wall_due['state'] = wall + 1.0
            self.state()
        if wall >= self._wall_due['scaling']:
            self._wall_due['scaling'] = wall + 0.5
            self.scaling_pub.publish(Float64(data=100.0))

    def _collect_depth(self) -> None:
        from bpp_sim.ros_conversions import camera_info_msg, depth_to_image_msg

        done = self.runtime.poll_images()
        if done is None:
            return
        stamp_s, images, decision = done
        started = time.process_time()
        stamp = time_msg(stamp_s)
        msgs = []
        silent = self.runtime.depth_silent()
        for k, depth in enumerate(images):
            info = self.runtime.cell.camera_info(k)
            frame = info['frame_id']
            image = depth_to_image_msg(depth, stamp, frame)
            info_msg = camera_info_msg(info['k'], info['width'], info['height'], stamp, frame,
                                       p=info['p'])
            if not silent:
                self.depth_pubs[k].publish(image)
                self.info_pubs[k].publish(info_msg)
            msgs.append((image, info_msg))
        if decision:
            self.decision_msgs = msgs
            self._wall_due['decision'] = time.monotonic() + DECISION_REPUBLISH
        self.publish_cpu += time.process_time() - started

    def _publish_diagnostics(self) -> None:
        """The time mode and the real-time factors achieved, on /diagnostics."""
        msg = DiagnosticArray()
        msg.header.stamp = self._stamp()
        mode = self.runtime.mode
        msg.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name='cell_node: time',
                                       hardware_id='bpp_sim', message=f'time mode {mode}',
                                       values=[KeyValue(key=k, value=v) for k, v in
                                               self.runtime.diagnostics().items()])]
        self.diag_pub.publish(msg)

    # -- CellOutputs: what the runtime publishes, when it says -------------------------------

    def clock(self) -> None:
        self.clock_pub.publish(Clock(clock=self._stamp()))

    def joints(self) -> None:
        names, q, qd = self.runtime.cell.joint_states()
        msg = JointState(name=names)
        # Stamped with the simulated time the positions were read at: the arm node compares
        # each state with its plan at this stamp.
        msg.header.stamp = self._stamp()
        msg.position, msg.velocity = [float(v) for v in q], [float(v) for v in qd]
        self.joint_pub.publish(msg)

    def parcels(self) -> None:
        from bpp_sim.ros_conversions import pose_msg

        msg = ParcelStates()
        msg.header.stamp = self._stamp()
        msg.header.frame_id = 'world'
        for box_id, state, pos, quat in self.runtime.parcel_states():
            msg.parcels.append(ParcelState(box_id=box_id, state=PARCEL_STATES[state],
                                           pose=pose_msg(pos, quat)))
        self.parcels_pub.publish(msg)

    def state(self) -> None:
        rt = self.runtime
        for c in rt.container_states():
            msg = PackingState(container_id=c['slot'], arrived=rt.arrived, **rt.counts)
            msg.header.stamp = self._stamp()
            msg.header.frame_id = f'container_{c["slot"]}'
            msg.boxes_placed = c['boxes_placed']
            msg.utilization = c['utilization']
            self.state_pub.publish(msg)

    def outcome(self, o: Outcome) -> None:
        from bpp_sim.ros_conversions import pose_msg

        msg = PlacementOutcome(box_id=o.box_id, container_id=o.container,
                               status=STATUS_CODES[o.status], reason=o.reason)
        msg.header.stamp = time_msg(o.stamp)
        msg.header.frame_id = f'container_{o.container}'
        if o.plan is not None:
            msg.planned_pose = pose_msg(o.plan.centre, o.plan.quat)
        if o.settled is not None:
            msg.settled_pose = pose_msg(o.settled['centre'], o.settled['quat'])
            msg.displacement = float(o.settled['displacement'])
            msg.tilt = float(o.settled['tilt'])
        self.outcome_pub.publish(msg)

    def decision_images_gone(self) -> None:
        self.decision_msgs = []

    def hold(self, wall: float) -> None:
        """The world waits: the decision image again now and then (a late joiner, a lost
        one)."""
        if self.decision_msgs and wall >= self._wall_due['decision'] and \
                not self.runtime.depth_silent():
            self._wall_due['decision'] = wall + DECISION_REPUBLISH
            for k, (image, info) in enumerate(self.decision_msgs):
                self.depth_pubs[k].publish(image)
                self.info_pubs[k].publish(info)

    # -- inputs ------------------------------------------------------------------------------

    def _on_fault_params(self, params):
        from rcl_interfaces.msg import SetParametersResult

        for param in params:
            if param.name.startswith('fault_'):
                self.runtime.inject_fault(param.name[len('fault_'):], float(param.value))
        return SetParametersResult(successful=True)

    def _on_spawn(self, request: SpawnBox.Request, response: SpawnBox.Response):
        box = request.box
        status, reason = self.runtime.spawn(box.id, (box.size.x, box.size.y, box.size.z),
                                            box.mass)
        response.status = {'accepted': SpawnBox.Response.ACCEPTED,
                           'invalid': SpawnBox.Response.REJECTED_INVALID,
                           'busy': SpawnBox.Response.BUSY}[status]
        response.success, response.reason = status == 'accepted', reason
        return response

    def _on_placement(self, msg: Placement) -> None:
        from bpp_sim.ros_conversions import pose_to_arrays

        centre, quat = pose_to_arrays(msg.pose)
        self.runtime.planned_placement(msg.box_id, Plan(int(msg.container_id), centre, quat),
                                       to_seconds(msg.header.stamp))

    def _on_rejected(self, msg: PlacementOutcome) -> None:
        status = STATUSES[msg.status] if msg.status < len(STATUSES) else 'arm_failed'
        self.runtime.rejected(msg.box_id, status, msg.reason)

    def _on_suction(self, request: SetBool.Request, response: SetBool.Response):
        response.success, response.message = self.runtime.suction(bool(request.data))
        return response

    def _on_reset(self, request: ResetCell.Request, response: ResetCell.Response):
        self.decision_msgs = []
        response.message = self.runtime.reset(int(request.seed))
        response.success = True
        self.get_logger().info(response.message)
        return response

    def _on_change(self, request: ChangeContainer.Request,
                   response: ChangeContainer.Response):
        ok, response.message, change = self.runtime.change_container(int(request.slot))
        response.success = ok
        if change is not None:
            msg = response.change
            msg.header.stamp = self._stamp()
            msg.header.frame_id = f'container_{change["slot"]}'
            msg.slot, msg.closed_id, msg.new_id = (change['slot'], change['closed_id'],
                                                   change['new_id'])
            msg.boxes, msg.utilization = change['boxes'], float(change['utilization'])
            msg.ready_at = time_msg(change['ready_at'])
            self.change_pub.publish(msg)
        return response

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        from bpp_sim.ros_conversions import joint_path

        if self.runtime.load_trajectory(joint_path(msg)):
            return
        # When it starts, for the arm node (a late one starts now, not at its stamp).
        self.start_pub.publish(Clock(clock=time_msg(self.runtime.tracker.start)))

    def _on_ack(self, msg: ArmLockstep) -> None:
        if self.runtime.acknowledged(to_seconds(msg.stamp), msg.box_id, bool(msg.goal_ended),
                                     bool(msg.goal_succeeded)):
            self._tick()   # step on at once: the arm node is waiting for the next state

    def _on_queue(self, msg: BoxQueue) -> None:
        self.runtime.feed(bool(msg.boxes))

    def destroy_node(self) -> None:
        self.get_logger().info(self.runtime.report())
        self.runtime.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    spin_node(CellNode, args)


if __name__ == '__main__':
    main()
