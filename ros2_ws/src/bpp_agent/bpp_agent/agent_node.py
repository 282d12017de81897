"""The agent node: from the depth camera and the conveyor queue to a placement the arm executes.

Closed loop: every decision starts from the latest observed heightmap (a depth image stamped
after the previous box had settled and the arm was done), never from the agent's own belief.
Freshness is judged by the images' stamps on the node's clock: simulated time with the
simulated cell (use_sim_time), wall time with a real camera.
The believed heightmap (the observed one with the chosen box added) is published beside the
observed one so the gap can be measured.

Topics (all remappable; a REP 118 camera and the real driver need only remapping):
  subscribes  /cell/container_<k>/depth/image (32FC1 or 16UC1), .../depth/camera_info (sensor
              QoS), /conveyor/queue (latched), /cell/placement_outcome
  publishes   /agent/placement (bpp_msgs/Placement), /agent/heightmap/observed and
              /agent/heightmap/believed (32FC1 metres, container grid), /agent/decision_ms
              (std_msgs/Float64), /agent/rejected (PlacementOutcome: boxes the agent could not
              place: no fit, or the arm failed; the cell turns them into the box's outcome)
  action      /execute_placement (bpp_msgs/action/ExecutePlacement) client
  service     /cell/change_container (bpp_msgs/ChangeContainer) client: a container the
              change rule calls full (bpp_agent.container_changes) is changed for an empty one
              before the next decision; the decision after it waits for an image of the
              empty container
"""

from __future__ import annotations

import math
import os
import sys
import time

from bpp_agent.policy import CELL_FALLBACK, CELL_POLICY
from bpp_arm.planning import grasp_in_parcel
from bpp_arm.ros_main import spin_node
from bpp_arm.ros_time import time_msg, to_seconds
from bpp_msgs.action import ExecutePlacement
from bpp_msgs.msg import BoxQueue, Placement, PlacementOutcome
from bpp_msgs.srv import ChangeContainer
from bpp_sim.robot_packable import RELEASE_CLEARANCE, RELEASE_HEIGHT
import numpy as np
from rclpy.action import ActionClient
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Float64

QUEUE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
EVENTS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

IDLE, EXECUTING, WAIT_OUTCOME, CHANGING = 'idle', 'executing', 'wait_outcome', 'changing'


def sim_camera_poses(container_size: tuple[float, float, float], n_containers: int
                     ) -> list[float]:
    """The simulated cell's cameras (bpp_sim.physics defaults): over each container's centre
    at the mount height, looking straight down, image x along container x; 7 numbers each."""
    from bpp_sim.physics.camera import CameraParams

    pose = [container_size[0] / 2, container_size[1] / 2, CameraParams().mount_height,
            1.0, 0.0, 0.0, 0.0]
    return pose * n_containers


def pose_matrix(pose7: list[float]) -> np.ndarray:
    """4x4 transform from [x, y, z, qx, qy, qz, qw]."""
    x, y, z, qx, qy, qz, qw = (float(v) for v in pose7)
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not n > 0:
        raise ValueError(f'camera pose quaternion is zero: {pose7}')
    qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
    t = np.eye(4)
    t[:3, :3] = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                 [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                 [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]]
    t[:3, 3] = (x, y, z)
    return t


def fresh_after(now: float, outcome_stamp: float | None, settle_margin: float) -> float:
    """The earliest stamp of a depth image the next decision may start from, once the box
    before is done (the arm's result in and, with a cell that reports outcomes, its outcome).

    With an outcome: settle_margin after it, by its stamp (the simulated cell renders no image
    while the arm or a held parcel is in a camera's view, so a fresh image shows the settled
    container). Without one (a lab cell): settle_margin after now, the arm's result. Stamps
    and now are on one clock (simulated with the simulated cell)."""
    if outcome_stamp is None:
        return now + settle_margin
    return outcome_stamp + settle_margin


class AgentNode(Node):
    def __init__(self) -> None:
        super().__init__('agent_node')
        d = self.declare_parameter
        d('policy', CELL_POLICY, ParameterDescriptor(
            description='policy name for bpp_agent.policy.make_policy (ppo, dqn or a '
                        'heuristic)'))
        d('fallback_policy', CELL_FALLBACK, ParameterDescriptor(
            description='heuristic run when policy is learnt, checkpoint is empty and no '
                        'shipped checkpoint fits this node\'s setting (another container or '
                        'rule); empty: fail instead'))
        d('checkpoint', '', ParameterDescriptor(
            description='dqn / ppo checkpoint; empty: the shipped one trained for this '
                        'node\'s grid, rule, orientations and generator'))
        d('allow_mismatch', False, ParameterDescriptor(
            description='run a checkpoint trained for another rule, orientations or '
                        'generator (the grid must always be its own)'))
        d('container_size', [1.2, 0.8, 0.8], ParameterDescriptor(
            description='inner container length, width, height (m)'))
        d('cell_size', 0.01, ParameterDescriptor(
            description='heightmap cell (m); box sizes are rounded up to whole cells',
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=0.5)]))
        d('n_containers', 1, ParameterDescriptor(
            description='containers, each with its own depth camera topics container_<k>',
            integer_range=[IntegerRange(from_value=1, to_value=8, step=1)]))
        d('camera_poses', [0.0], ParameterDescriptor(
            description='per container, the optical frame in the container frame: '
                        'x y z qx qy qz qw (7 numbers per container); [0.0]: the simulated '
                        'cell\'s cameras (a real camera needs its calibrated pose here)'))
        d('rule', 'com', ParameterDescriptor(
            description='stability rule judged on the observed heightmap: flat, com, '
                        'support-ratio, none'))
        d('orientations', 'yaw', ParameterDescriptor(description='none or yaw'))
        d('generator', 'extreme', ParameterDescriptor(description='grid or extreme'))
        d('support_ratio', 0.8, ParameterDescriptor(
            description='least supported share of the footprint (rule support-ratio)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1.0)]))
        d('max_candidates', 0, ParameterDescriptor(
            description='candidate list length the policy sees; 0: no limit',
            integer_range=[IntegerRange(from_value=0, to_value=100000, step=1)]))
        d('occlusion', 'ray-bound', ParameterDescriptor(
            description='how blind heightmap cells are filled: ray-bound (the sight line '
                        'grazing the nearest seen cell, as the physics env), neighbour-max or '
                        'full'))
        d('remember_blind', True, ParameterDescriptor(
            description='blind cells keep the camera\'s earlier view of them where nothing can '
                        'have changed since (as the physics env; bpp_sim.physics.observer)'))
        d('placement_margin', 0.02, ParameterDescriptor(
            description='added to a box\'s length and width (m) before it is rounded up to '
                        'cells: the gap a real arm needs to set a box beside a wall or another '
                        'box without touching it (half on each side)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.2)]))
        d('support_margin', 0.0, ParameterDescriptor(
            description='rule com: the box\'s centre of mass at least this far (m) inside its '
                        'support polygon, so a box set down a few mm off its plan still stands '
                        '(0: the rule as published)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.1)]))
        d('level_tolerance', 0.01, ParameterDescriptor(
            description='height steps up to this (m) under a footprint count as level (a '
                        'camera sees a cell or two of them where boxes settled a few mm off), '
                        'rounded down to cells; the box rests on the highest point under it',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.1)]))
        d('snap', 0.01, ParameterDescriptor(
            description='footprints may also reach this far (m) onto a neighbour\'s observed '
                        'edge, rounded down to cells',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.1)]))
        d('release_height', RELEASE_HEIGHT, ParameterDescriptor(
            description='the box is let go this far (m) above where it will rest, so the arm '
                        'never presses it into what is below',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.1)]))
        d('robot_packable', True, ParameterDescriptor(
            description='offer the policy only placements the arm can make without a '
                        'collision: the reachability map (bpp_arm.reachability, of the cell\'s '
                        'layout for n_containers and container_size) masks the candidates, '
                        'then the choice is planned with collision checks against the observed '
                        'stacks (the next choice if it fails; docs/arm.md)'))
        d('refine_tries', 5, ParameterDescriptor(
            description='choices planned in full before the box counts as fitting nowhere',
            integer_range=[IntegerRange(from_value=1, to_value=100, step=1)]))
        d('corner_push', 0.0, ParameterDescriptor(
            description='lean each release this far (m) toward the -x / -y wall or neighbour '
                        'the box is planned against (as the direct-mode physics env does with '
                        '0.01), so it ends flush there instead of a placement-margin gap away; '
                        '0 (default): off. With 0.01 the arm touched down on neighbours\' '
                        'edges far more often and the cell packed less (docs/graph.md)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.05)]))
        d('slide_any_side', True, ParameterDescriptor(
            description='also lean toward a +x / +y wall or neighbour where the box touches one '
                        'there and nothing on the opposite side (corner_push > 0)'))
        d('release_clearance', RELEASE_CLEARANCE, ParameterDescriptor(
            description='the release is moved (within corner_push + half the placement margin '
                        '+ this) so the box stands this far (m) from the walls and from every '
                        'observed point above its bottom: the arm lowers it straight down, and '
                        'a box planned a millimetre into a neighbour the cells rounded off '
                        'brushes its side all the way down',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.02)]))
        d('clear_release', True, ParameterDescriptor(
            description='move the release clear of the walls and the observed neighbours '
                        '(release_clearance); false: as planned plus the corner_push lean'))
        d('wait_for_outcome', True, ParameterDescriptor(
            description='after the arm is done, wait for the cell\'s PlacementOutcome of the '
                        'box (the simulated cell); false for a lab cell without an outcome '
                        'publisher: go on once the arm is done'))
        d('arm_wait', 30.0, ParameterDescriptor(
            description='seconds a goal waits for the arm\'s action server to be discovered '
                        'before the box is reported ARM_FAILED',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=600.0)]))
        d('arm_feedback_timeout', 10.0, ParameterDescriptor(
            description='wall seconds a goal may go without feedback from the arm before its '
                        'box is reported ARM_FAILED (the arm node died with it)',
            floating_point_range=[FloatingPointRange(from_value=0.5, to_value=600.0)]))
        d('depth_reliability', 'reliable', ParameterDescriptor(
            description='QoS reliability of the depth and camera_info subscriptions: reliable '
                        '(the simulated cell, the RealSense and Zivid drivers\' default: lost '
                        'fragments are sent again) or best_effort (a camera that publishes with '
                        'sensor-data QoS)'))
        d('depth_wait_warning', 5.0, ParameterDescriptor(
            description='wall seconds a box may wait for a fresh depth image before the node '
                        'says so (and again every as many seconds)',
            floating_point_range=[FloatingPointRange(from_value=0.1, to_value=600.0)]))
        d('settle_margin', 0.3, ParameterDescriptor(
            description='seconds after the outcome before a depth image counts as fresh',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=10.0)]))
        d('change_on_no_fit', False, ParameterDescriptor(
            description='a parcel that fits in no container: close the fullest, put an empty '
                        'one in its place and try the parcel again (the packing env\'s stream '
                        'protocol); false: the parcel goes to the reject lane'))
        d('change_idle_arrivals', 0, ParameterDescriptor(
            description='close a used container that took none of the last this many parcels '
                        '(0: off)',
            integer_range=[IntegerRange(from_value=0, to_value=100000, step=1)]))
        d('change_fill_level', 0.0, ParameterDescriptor(
            description='close a container whose packed volume reached this share of its own '
                        '(0: off)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1.0)]))
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        self._configure(p)

        self.placement_pub = self.create_publisher(Placement, '/agent/placement', EVENTS_QOS)
        self.rejected_pub = self.create_publisher(PlacementOutcome, '/agent/rejected',
                                                  EVENTS_QOS)
        self.observed_pub = self.create_publisher(Image, '/agent/heightmap/observed', 10)
        self.believed_pub = self.create_publisher(Image, '/agent/heightmap/believed', 10)
        self.decision_pub = self.create_publisher(Float64, '/agent/decision_ms', 10)
        self.arm = ActionClient(self, ExecutePlacement, '/execute_placement')
        self.change_client = self.create_client(ChangeContainer, '/cell/change_container')
        self.change_refused: str | None = None   # the box a change was refused for
        self.placed_volume: dict[str, float] = {}   # box -> its volume (m^3), decided
        self.depth: list[tuple[float, Image] | None] = [None] * self.n_containers
        self.info: list[CameraInfo | None] = [None] * self.n_containers
        reliability = self.get_parameter('depth_reliability').value
        if reliability not in ('reliable', 'best_effort'):
            raise ValueError(f'depth_reliability must be reliable or best_effort, got '
                             f'{reliability!r}')
        depth_qos = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE) \
            if reliability == 'reliable' else qos_profile_sensor_data
        for k in range(self.n_containers):
            base = f'/cell/container_{k}/depth'
            self.create_subscription(Image, f'{base}/image',
                                     lambda m, k=k: self._on_depth(k, m), depth_qos)
            self.create_subscription(CameraInfo, f'{base}/camera_info',
                                     lambda m, k=k: self._on_info(k, m), depth_qos)
        self.create_subscription(BoxQueue, '/conveyor/queue', self._on_queue, QUEUE_QOS)
        self.create_subscription(PlacementOutcome, '/cell/placement_outcome', self._on_outcome,
                                 EVENTS_QOS)
        self.queue: BoxQueue | None = None
        self.state = IDLE
        self.current: str | None = None
        self.outcome_seen = False  # the cell's outcome for current came before the arm's result
        self.outcome_stamp: float | None = None   # its stamp (s), when it came
        self.fresh_after = 0.0     # depth images stamped after this (ROS time, s) are fresh
        # A goal sent before the action server is discovered is lost (as after a restart of
        # this node): it waits here until the server is ready, or arm_wait runs out.
        self.pending_goal: tuple[ExecutePlacement.Goal, float] | None = None
        self.waiting_since: float | None = None   # wall time a box began to wait for depth
        self.warned_at = 0.0
        self.last_feedback: float | None = None   # wall time of the goal's latest feedback
        self.arm_feedback_timeout = float(self.get_parameter('arm_feedback_timeout').value)
        self.depth_wait_warning = float(self.get_parameter('depth_wait_warning').value)
        # Polling runs on the steady clock: in simulation the world may wait for this node's
        # decision, and a timer on the simulated clock would wait with it.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, self._send_pending_goal, clock=steady)
        self.create_timer(0.05, self._tick, clock=steady)
        self.get_logger().info(f'policy {self.policy.name}, grid {self.spec.shape} x '
                               f'{self.spec.height}, rule {self.rule}')

    def _configure(self, p) -> None:
        from bpp_agent.policy import LEARNT, make_policy, policy_for_setting
        from bpp_sim.packing.container import ContainerSpec

        self.cell_size = float(p('cell_size'))
        self.spec = ContainerSpec.from_metres(tuple(p('container_size')), self.cell_size)
        self.n_containers = int(p('n_containers'))
        poses = list(p('camera_poses'))
        if poses == [0.0]:
            poses = sim_camera_poses(tuple(p('container_size')), self.n_containers)
        if len(poses) != 7 * self.n_containers:
            raise ValueError(f'camera_poses needs 7 numbers per container '
                             f'({7 * self.n_containers}), got {len(poses)}')
        self.camera_poses = [pose_matrix(poses[7 * k:7 * k + 7])
                             for k in range(self.n_containers)]
        self.rule, self.orientations = p('rule'), p('orientations')
        self.generator, self.support_ratio = p('generator'), float(p('support_ratio'))
        self.max_candidates = int(p('max_candidates')) or None
        self.occlusion, self.settle_margin = p('occlusion'), float(p('settle_margin'))
        # What the planner sees, as the direct-mode physics env sees it (the same observer).
        from bpp_sim.physics.cell import RELEASE_SLACK
        from bpp_sim.physics.env import PhysicsOptions
        from bpp_sim.physics.observer import HeightmapObserver, release_reach_cells

        # As the physics env reads its observed heightmap (PackingConfig.level_tolerance, snap).
        self.tolerance_cells = int(np.floor(float(p('level_tolerance')) / self.cell_size + 1e-9))
        self.observer = HeightmapObserver(
            self.n_containers, self.spec.shape, self.cell_size, self.spec.height,
            # The lean, but never less than the env's default: a touch-down release slides too.
            release_reach_cells(self.cell_size,
                                max(float(p('corner_push')), PhysicsOptions().corner_push),
                                RELEASE_SLACK),
            remember_blind=bool(p('remember_blind')), top_slack_cells=self.tolerance_cells)
        self.observed_stamp = [None] * self.n_containers   # the image each view came from
        self.points = [None] * self.n_containers   # each view's points (clear_release)
        self.margin = float(p('placement_margin'))
        self.snap_cells = int(np.floor(float(p('snap')) / self.cell_size + 1e-9))
        self.support_margin_cells = float(p('support_margin')) / self.cell_size
        self.release_height = float(p('release_height'))
        self.corner_push = float(p('corner_push'))
        self.slide_any_side = bool(p('slide_any_side'))
        self.release_clearance = float(p('release_clearance')) if bool(p('clear_release')) \
            else None
        self.wait_for_outcome = bool(p('wait_for_outcome'))
        from bpp_agent.container_changes import ChangeRule, ContainerLedger

        size = tuple(float(v) for v in p('container_size'))
        self.refine_tries = int(p('refine_tries'))
        self.checker = None
        if bool(p('robot_packable')):
            from bpp_arm.layout import CellLayout
            from bpp_arm.reachability import PlaceChecker
            self.checker = PlaceChecker(CellLayout.for_cell(self.n_containers, size))
        self.ledger = ContainerLedger(
            self.n_containers, size[0] * size[1] * size[2],
            ChangeRule(on_no_fit=bool(p('change_on_no_fit')),
                       idle_arrivals=int(p('change_idle_arrivals')),
                       fill_level=float(p('change_fill_level'))))
        # The checkpoint trained for this node's grid, rule, orientations and candidates (an
        # error listing the shipped ones otherwise, unless allow_mismatch or the fallback).
        name, checkpoint, note = policy_for_setting(
            p('policy'), p('checkpoint') or None, self.spec.shape,
            fallback=p('fallback_policy') or None, rule=self.rule,
            orientations=self.orientations, candidates=self.generator,
            allow_mismatch=bool(p('allow_mismatch')))
        if note:
            self.get_logger().warning(note)
        elif checkpoint:
            self.get_logger().info(f'{name} checkpoint {checkpoint}')
        self.policy = make_policy(name, **({'checkpoint': checkpoint} if checkpoint else {}))
        self.policy.reset()
        if name in LEARNT:
            self.policy.require_grid(self.spec.shape)
            trained = self.policy.config.env
            if getattr(trained, 'placement_margin', self.margin) != self.margin:
                self.get_logger().warning(f'placement_margin is {self.margin}; the checkpoint '
                                          f'was trained with {trained.placement_margin}')

    # -- inputs ------------------------------------------------------------------------------

    def _on_depth(self, k: int, msg: Image) -> None:
        # Freshness by the image's own stamp: a render may have started before the outcome.
        self.depth[k] = (to_seconds(msg.header.stamp), msg)
        self._tick()

    def _on_info(self, k: int, msg: CameraInfo) -> None:
        self.info[k] = msg

    def _on_queue(self, msg: BoxQueue) -> None:
        self.queue = msg
        self._tick()

    def _on_outcome(self, msg: PlacementOutcome) -> None:
        volume = self.placed_volume.pop(msg.box_id, None)
        if volume is not None and msg.status in (PlacementOutcome.PLACED,
                                                 PlacementOutcome.TOPPLED):
            self.ledger.placed(int(msg.container_id), volume)
        if msg.box_id != self.current:
            return
        self.outcome_stamp = to_seconds(msg.header.stamp)
        if self.state == WAIT_OUTCOME:
            self._done()
        else:
            self.outcome_seen = True

    def _done(self) -> None:
        self.current = None
        self.state = IDLE
        self.fresh_after = fresh_after(self._now(), self.outcome_stamp, self.settle_margin)
        self.outcome_stamp = None

    # -- the loop ----------------------------------------------------------------------------

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _tick(self) -> None:
        if self.state == EXECUTING:
            self._check_arm_alive()
        if self.state != IDLE or self.queue is None:
            return
        q = self.queue
        if not q.boxes or not q.at_pick_station:
            self.waiting_since = None
            return
        if any(d is None or d[0] < self.fresh_after for d in self.depth) or \
                any(i is None for i in self.info):
            self._waiting_for_depth()
            return
        self.waiting_since = None
        self._decide(q)

    def _waiting_for_depth(self) -> None:
        """A box waits and no fresh image came: say so (every depth_wait_warning wall s); a
        stale image is never used."""
        now = time.monotonic()
        if self.waiting_since is None:
            self.waiting_since, self.warned_at = now, now
        elif now - self.warned_at >= self.depth_wait_warning:
            self.warned_at = now
            stamps = [None if d is None else round(d[0], 3) for d in self.depth]
            self.get_logger().warning(
                f'{self.queue.boxes[0].id} waits: no fresh depth image for '
                f'{now - self.waiting_since:.0f} s (need one stamped after '
                f'{self.fresh_after:.3f} s; latest {stamps}, camera info '
                f'{"in" if all(i is not None for i in self.info) else "missing"})')

    def _check_arm_alive(self) -> None:
        """A goal in flight whose arm node died never ends by itself, and a restarted server
        does not know it (nor does discovery say the old one is gone before its lease runs
        out): with no feedback for arm_feedback_timeout wall seconds the box is ARM_FAILED.
        The arm node sends feedback with every joint state it acts on."""
        if self.pending_goal is not None or self.last_feedback is None:
            return   # not sent yet (_send_pending_goal waits for the server), or not accepted
        silent = time.monotonic() - self.last_feedback
        if silent > self.arm_feedback_timeout:
            self.last_feedback = None
            self._arm_failed(f'no feedback from the arm for {silent:.0f} s: its node may have '
                             f'died with the goal in flight')

    def observe(self) -> np.ndarray:
        """(n, L, W) observed heights in cells: each container's latest depth image, taken by
        the observer once (its memory of blind cells moves on with every new view)."""
        from bpp_sim.physics.heightmap import heightmap_from_depth
        from bpp_sim.ros_conversions import image_msg_to_depth, intrinsics_from_camera_info

        for k in range(self.n_containers):
            stamp = self.depth[k][0]
            if self.observed_stamp[k] == stamp:
                continue
            depth = image_msg_to_depth(self.depth[k][1])
            k_mat = intrinsics_from_camera_info(self.info[k])
            obs = heightmap_from_depth(depth, k_mat, self.camera_poses[k], self.spec.shape,
                                       self.cell_size, self.spec.height * self.cell_size,
                                       occlusion=self.occlusion)
            self.observer.update(k, obs)
            self.observed_stamp[k] = stamp
            self.points[k] = obs.points
        return self.observer.cells

    def footprint_cells(self, size_m: tuple[float, float, float]) -> tuple[int, int, int]:
        """The cells a box is planned with: its footprint grown by the placement margin
        (ValueError for a size that is not three finite positive numbers)."""
        if len(size_m) != 3 or not all(math.isfinite(v) and v > 0 for v in size_m):
            raise ValueError(f'size {list(size_m)} is not three finite positive numbers (m)')
        return self.spec.box_cells(size_m, self.margin)

    def _pick_in_base(self, stamped) -> tuple[np.ndarray, float] | None:
        """Where the parcel waits (the conveyor's pick pose) in the arm's base, as the arm node
        will read it; None (the layout's pick station) when it has no known frame."""
        p, o = stamped.pose.position, stamped.pose.orientation
        if not stamped.header.frame_id and not (p.x or p.y or p.z):
            return None
        yaw = math.atan2(2.0 * (o.w * o.z + o.x * o.y), 1.0 - 2.0 * (o.y * o.y + o.z * o.z))
        return self.checker.pick_in_base(stamped.header.frame_id, (p.x, p.y, p.z), yaw)

    def _place_centre(self, cands, index: int, size_m) -> np.ndarray:
        """Where the goal will send candidate `index`'s box centre (its container's frame,
        m)."""
        return np.array(self.release_centre(cands.at(index), size_m))

    def release_centre(self, c, size_m) -> tuple[float, float, float]:
        """The box centre a Placement for candidate row `c` carries (its container's frame,
        m): the real box (smaller than its rounded-up cells) centred in its cell rectangle,
        moved by release_lean, resting on the surface (its top at z + its real height)."""
        cs = self.cell_size
        dx, dy, _ = c['size']
        ext = (size_m[1], size_m[0]) if c['orientation'] != 0 else (size_m[0], size_m[1])
        lean = self.release_lean(int(c['container']), int(c['x']), int(c['y']), int(dx),
                                 int(dy), int(c['z']), (ext[0] / 2, ext[1] / 2))
        return ((c['x'] + dx / 2) * cs + lean[0], (c['y'] + dy / 2) * cs + lean[1],
                c['z'] * cs + size_m[2] / 2)

    def _descend_clear(self, cands, index: int, size_m, heights_m) -> str | None:
        """The quick look before the full plan: None when the straight descend to candidate
        `index` clears the observed stacks on one of the reachability map's branches."""
        c = cands.at(index)
        why = self.checker.descend_check(int(c['container']),
                                         self._place_centre(cands, index, size_m),
                                         tuple(size_m), int(c['orientation'] != 0),
                                         list(heights_m), self.release_height,
                                         grasp=c['grasp'])
        if why is not None:
            self.get_logger().info(f'candidate {index} is not robot-packable: {why}')
        return why

    def _plannable(self, cands, index: int, size_m, heights_m, pick=None) -> str | None:
        """None when the pick-and-place to candidate `index` plans clear of the observed
        stacks, the walls, the conveyor and the pedestal (as the arm node will plan it, from
        the ready pose); else why not."""
        from bpp_arm.planning import PlanningError

        c = cands.at(index)
        centre = self._place_centre(cands, index, size_m)
        try:
            self.checker.plan(int(c['container']), centre, tuple(size_m),
                              int(c['orientation'] != 0), list(heights_m),
                              self.release_height, pick=pick, grasp=c['grasp'])
        except PlanningError as exc:
            self.get_logger().info(f'candidate {index} is not robot-packable: {exc}')
            return str(exc)
        return None

    def next_box_cells(self, boxes) -> np.ndarray:
        """(k, 3) cells of the visible next boxes, leaving out those with a bad size: the cell
        rejects them when they arrive, and they must never stop this node."""
        cells = []
        for b in boxes:
            try:
                cells.append(self.footprint_cells((b.size.x, b.size.y, b.size.z)))
            except ValueError:
                continue
        return np.array(cells, dtype=np.float32).reshape(-1, 3)

    def release_lean(self, k: int, x: int, y: int, dx: int, dy: int, z: int,
                     half: tuple[float, float]) -> tuple[float, float]:
        """(bx, by) m added to the planned centre of a box on cells (x, y, dx, dy) at height
        z (cells) of container k, whose real half extents are `half` (m): the lean and, with
        clear_release, the clearance of bpp_sim.physics.placement.release_offset, judged on the
        observed heightmap and points as the direct-mode physics env judges them."""
        from bpp_sim.physics.placement import release_offset, resting_bottom

        heights_m = self.observer.observed_m[k]
        bottom = resting_bottom(heights_m, self.observer.cells[k], x, y, dx, dy, z,
                                self.cell_size)
        return release_offset(heights_m, self.points[k], x, y, dx, dy, bottom, self.cell_size,
                              half, self.corner_push, self.slide_any_side, self.margin,
                              self.release_clearance)

    def _decide(self, q: BoxQueue) -> None:
        from bpp_sim.packing.candidates import heightmap_candidates, heightmaps_after
        from bpp_sim.robot_packable import (MAX_REACHABLE_EXTREMES, packable_candidates,
                                            reach_mask, select)
        from bpp_sim.ros_conversions import heightmap_to_image_msg, pose_msg, yaw_quaternion

        start, cpu_start = time.perf_counter(), time.thread_time()
        box = q.boxes[0]
        size_m = (box.size.x, box.size.y, box.size.z)
        self.current = box.id
        self.outcome_seen = False
        try:
            box_cells = self.footprint_cells(size_m)
        except ValueError as exc:   # a lab cell feeds what it measured: never crash on it
            self._reject(box.id, PlacementOutcome.REJECTED_INVALID, f'box {box.id}: {exc}')
            return
        due = self.ledger.due() if self.change_refused != box.id else None
        if due is not None and self._request_change(box.id, *due):
            return
        cells = self.observe()
        split = {'observe': time.perf_counter()}
        heights_m = self.observer.observed_m
        cands, mask = heightmap_candidates(
            cells, box_cells, self.spec.height, orientations=self.orientations, rule=self.rule,
            generator=self.generator, support_ratio=self.support_ratio,
            max_candidates=self.max_candidates, tolerance=self.tolerance_cells,
            snap=self.snap_cells, snap_onto=self.observer.partial,
            support_margin=self.support_margin_cells)
        # Everything decided is stamped with the time of the images it was decided from (the
        # newest): the arm node plans from a joint state at least that recent.
        stamp = time_msg(max(self.depth[k][0] for k in range(self.n_containers)))
        for k in range(self.n_containers):
            self.observed_pub.publish(heightmap_to_image_msg(heights_m[k], stamp,
                                                             f'container_{k}'))
        if not mask.any():
            fullest = self.ledger.fullest()
            if self.ledger.rule.on_no_fit and fullest is not None and \
                    self.change_refused != box.id and self._request_change(
                        box.id, fullest, f'{box.id} fits in no open container'):
                return
            return self._no_fit(box.id, start, f'no feasible placement for {box_cells} cells '
                                f'in any container (rule {self.rule})')
        check = quick = None
        if self.checker is not None:
            split['candidates'] = time.perf_counter()

            def reach(cs, m):
                return reach_mask(self.checker, cs, m, self.cell_size, size_m[2],
                                  self.release_height, self.orientations, list(heights_m),
                                  box_lw=size_m[:2])
            # When the arm reaches none of the generator's points: those of the region it
            # reaches.
            cands, mask, _ = packable_candidates(
                cands, mask, reach, cells, box_cells, self.spec.height,
                limit=self.max_candidates or MAX_REACHABLE_EXTREMES,
                orientations=self.orientations, rule=self.rule,
                support_ratio=self.support_ratio, tolerance=self.tolerance_cells,
                support_margin=self.support_margin_cells)
            pick = self._pick_in_base(q.pick_pose)
            check = lambda i: self._plannable(cands, i, size_m, heights_m, pick)  # noqa: E731
            quick = lambda i: self._descend_clear(cands, i, size_m, heights_m)  # noqa: E731
            if not mask.any():
                return self._no_fit(box.id, start, f'no robot-packable placement for '
                                    f'{box_cells} cells (the arm reaches none of the '
                                    f'feasible ones without a collision)')
        next_boxes = self.next_box_cells(q.boxes[1:])
        obs = {'heightmaps': cells.astype(np.float32),
               'box': np.asarray(box_cells, dtype=np.float32), 'next_boxes': next_boxes}
        # The containers' ages (ids grow with each change): the multi-container heuristics
        # fill the oldest first.
        split['mask'] = time.perf_counter()
        action, score, failed = select(self.policy, obs,
                                       {'action_mask': mask, 'candidates': cands,
                                        'container_ids': list(self.ledger.ids)},
                                       check, self.refine_tries, quick=quick)
        if action is None:
            return self._no_fit(box.id, start, f'no robot-packable placement: {len(failed)} '
                                f'choices could not be planned; first: '
                                f'{failed[0] if failed else "none"}')
        c = cands.at(action)
        self.ledger.arrival(int(c['container']))
        self.placed_volume[box.id] = size_m[0] * size_m[1] * size_m[2]
        believed = heightmaps_after(cells, cands)[action].astype(np.float32) * self.cell_size
        decision_ms = (time.perf_counter() - start) * 1e3
        # Where the time went: observe, candidates, mask (with robot_packable), the policy with
        # its swept checks (ms).
        marks, last, parts = sorted(split.items(), key=lambda kv: kv[1]), start, []
        for name, t in marks + [('policy', time.perf_counter())]:
            parts.append(f'{name} {(t - last) * 1e3:.0f}')
            last = t
        checks = len(failed) + (1 if self.checker is not None else 0)
        # This thread's: the decision's own work, not the DDS threads' nor other processes'.
        cpu_ms = (time.thread_time() - cpu_start) * 1e3
        self.decision_pub.publish(Float64(data=decision_ms))
        self.believed_pub.publish(heightmap_to_image_msg(believed, stamp,
                                                         f'container_{c["container"]}'))

        cs = self.cell_size
        dx, dy, dz = c['size']
        yaw = 0.0 if c['orientation'] == 0 else math.pi / 2
        real_h = size_m[2]
        ext = (size_m[1], size_m[0]) if yaw else (size_m[0], size_m[1])
        centre = self.release_centre(c, size_m)
        lean = (centre[0] - (c['x'] + dx / 2) * cs, centre[1] - (c['y'] + dy / 2) * cs)
        frame = f'container_{c["container"]}'
        placement = Placement(box_id=box.id, container_id=c['container'],
                              candidate_index=int(action), score=float(score),
                              policy=self.policy.name)
        placement.header.stamp, placement.header.frame_id = stamp, frame
        placement.pose = pose_msg(centre)
        placement.pose.orientation = yaw_quaternion(yaw)
        placement.extents.x, placement.extents.y, placement.extents.z = ext[0], ext[1], real_h
        self.placement_pub.publish(placement)
        # The next view may show its top there (the observer's memory of blind cells).
        self.observer.expect(int(c['container']), int(c['x']), int(c['y']), int(dx), int(dy),
                             c['z'] * cs + real_h)

        goal = ExecutePlacement.Goal(box=box, pick_pose=q.pick_pose)
        goal.place_pose.header.stamp, goal.place_pose.header.frame_id = stamp, frame
        goal.place_pose.pose = pose_msg((centre[0], centre[1],
                                         c['z'] * cs + real_h + self.release_height))
        goal.place_pose.pose.orientation = yaw_quaternion(yaw)
        goal.grasp_offset.x, goal.grasp_offset.y = grasp_in_parcel(c['grasp'], yaw)
        self.get_logger().info(f'{box.id} -> container {c["container"]} cell ({c["x"]}, '
                               f'{c["y"]}, {c["z"]}) lean ({lean[0]:+.3f}, {lean[1]:+.3f}) m '
                               f'grasp ({c["grasp"][0]:+.3f}, {c["grasp"][1]:+.3f}) m '
                               f'yaw {yaw:.2f} score {score:.3f} ({decision_ms:.1f} ms: '
                               f'{", ".join(parts)}; {checks} swept checks; thread CPU '
                               f'{cpu_ms:.1f} ms)')
        self.state = EXECUTING
        if not self.arm.server_is_ready():
            self.get_logger().warning('arm action server not ready; waiting for it')
        self.pending_goal = (goal, time.monotonic() + float(self.get_parameter('arm_wait').value))
        self._send_pending_goal()

    def destroy_node(self) -> None:
        # The planning scene's PyBullet client goes with the node, not at interpreter exit.
        if getattr(self, 'checker', None) is not None:
            self.checker.close()
            self.checker = None
        super().destroy_node()

    # -- container changes -------------------------------------------------------------------

    def _request_change(self, box_id: str, slot: int, why: str) -> bool:
        """Ask the cell to change the container in `slot` before box_id is decided; False
        when the cell offers no change service (the box is decided as if no rule were set)."""
        if not self.change_client.service_is_ready():
            self.get_logger().warning(f'{why}, but the cell has no /cell/change_container '
                                      f'service: no change')
            return False
        self.get_logger().info(f'{why}: changing container slot {slot}')
        self.state, self.current = CHANGING, box_id
        self.change_client.call_async(ChangeContainer.Request(slot=slot)).add_done_callback(
            lambda f: self._on_change(f, box_id, slot))
        return True

    def _on_change(self, future, box_id: str, slot: int) -> None:
        response = future.result()
        self.state, self.current = IDLE, None
        if response is None or not response.success:
            # The box is decided without a change (and asks for none again).
            self.change_refused = box_id
            self.get_logger().warning(f'container change for slot {slot} refused: '
                                      f'{response.message if response else "no response"}')
            return
        change = response.change
        self.observer.clear(slot)
        self.ledger.changed(slot, change.new_id)
        # The next decision needs an image of the empty container.
        self.fresh_after = max(self.fresh_after, to_seconds(change.ready_at))
        self.get_logger().info(response.message)
        self._tick()

    def _send_pending_goal(self) -> None:
        if self.pending_goal is None:
            return
        goal, deadline = self.pending_goal
        if self.arm.server_is_ready():
            self.pending_goal = None
            box = goal.box.id
            self.last_feedback = time.monotonic()
            self.arm.send_goal_async(goal, feedback_callback=self._on_feedback).add_done_callback(
                lambda f: self._on_goal_response(f, box))
        elif time.monotonic() > deadline:
            self.pending_goal = None
            self._arm_failed('the arm\'s action server /execute_placement was not available '
                             f'within {self.get_parameter("arm_wait").value:g} s')

    def _on_feedback(self, _feedback) -> None:
        if self.last_feedback is not None:
            self.last_feedback = time.monotonic()

    def _on_goal_response(self, future, box: str) -> None:
        if box != self.current or self.state != EXECUTING:
            return   # a goal given up on (its server went away); its box has its outcome
        handle = future.result()
        if handle is None or not handle.accepted:
            self._arm_failed('the arm refused the goal')
            return
        handle.get_result_async().add_done_callback(lambda f: self._on_result(f, box))

    def _on_result(self, future, box: str) -> None:
        if box != self.current or self.state != EXECUTING:
            return
        wrapped = future.result()
        result = wrapped.result if wrapped is not None else None
        if result is None or not result.success:
            self._arm_failed(result.reason if result is not None else 'no result')
            return
        self.last_feedback = None
        self.get_logger().info(f'{self.current}: arm done in {result.cycle_time:.2f} s')
        if self.outcome_seen or not self.wait_for_outcome:
            self._done()
        else:
            self.state = WAIT_OUTCOME

    def _arm_failed(self, reason: str) -> None:
        self.last_feedback = None
        self.get_logger().error(f'{self.current}: arm failed: {reason}')
        self._reject(self.current, PlacementOutcome.ARM_FAILED, reason)

    def _no_fit(self, box_id: str, start: float, reason: str) -> None:
        """The box goes to the reject lane as fitting nowhere; the decision's time (from
        `start`, perf_counter s) is published as every decision's is."""
        self.ledger.arrival(None)
        self._reject(box_id, PlacementOutcome.REJECTED_NO_FIT, reason)
        self.decision_pub.publish(Float64(data=(time.perf_counter() - start) * 1e3))

    def _reject(self, box_id: str, status: int, reason: str) -> None:
        """Tell the cell this box will not be placed; its outcome then comes from the cell."""
        msg = PlacementOutcome(box_id=box_id, status=status, reason=reason)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.get_logger().warning(f'{box_id}: not placed: {reason}')
        self.rejected_pub.publish(msg)
        self.current = box_id
        self.state = WAIT_OUTCOME
        if self.outcome_seen or not self.wait_for_outcome:
            self._done()


def main(args: list[str] | None = None) -> None:
    spin_node(AgentNode, args)
    # The node is down and rclpy shut down. The interpreter's own teardown (collecting torch's
    # and PyBullet's objects) took 4-5 s here, 11 s and more on loaded cores, past a
    # supervisor's grace after SIGINT (faulthandler: garbage-collecting at exit); nothing is
    # left to write, so the process ends now.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == '__main__':
    main()
