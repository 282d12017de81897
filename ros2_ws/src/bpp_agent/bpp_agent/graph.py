"""Run the node graph of the packing cell as separate processes and watch one episode.

This is what `bpp demo` calls where ros2 launch is missing (the wheel environment): each node
is its own process (the console_scripts in install/<pkg>/lib/<pkg>/), all in one ROS domain
with loopback discovery; an observer node in this process records the run's topics to a
rosbag2 MCAP bag and collects the outcomes. The episode ends when the conveyor's queue is empty
(its end marker) and every box that arrived has its outcome; a node that dies first stops the
rest and raises GraphError with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import threading
import time

import numpy as np

from bpp_agent.policy import CELL_POLICY

# (package, executable) of each node, in start order: the cell first (it serves the others).
NODES: dict[str, tuple[str, str]] = {
    'cell_node': ('bpp_sim', 'cell_node'),
    'arm_node': ('bpp_arm', 'arm_node'),
    'agent_node': ('bpp_agent', 'agent_node'),
    'conveyor_node': ('bpp_sim', 'conveyor_node'),
}

# Topics recorded in the demo's bag: name -> type. Depth images are throttled (see Observer).
BAG_TOPICS: dict[str, str] = {
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/scaled_joint_trajectory_controller/joint_trajectory':
        'trajectory_msgs/msg/JointTrajectory',
    '/conveyor/queue': 'bpp_msgs/msg/BoxQueue',
    '/cell/placement_outcome': 'bpp_msgs/msg/PlacementOutcome',
    '/cell/packing_state': 'bpp_msgs/msg/PackingState',
    '/cell/container_change': 'bpp_msgs/msg/ContainerChange',
    '/cell/parcel_states': 'bpp_msgs/msg/ParcelStates',
    '/agent/placement': 'bpp_msgs/msg/Placement',
    '/agent/rejected': 'bpp_msgs/msg/PlacementOutcome',
    '/agent/heightmap/observed': 'sensor_msgs/msg/Image',
    '/agent/heightmap/believed': 'sensor_msgs/msg/Image',
    '/agent/decision_ms': 'std_msgs/msg/Float64',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/speed_scaling_state_broadcaster/speed_scaling': 'std_msgs/msg/Float64',
}
STATUS_NAMES = ('placed', 'rejected_no_fit', 'rejected_invalid', 'fell', 'toppled',
                'arm_failed')


# The agent node's decision setting in the demo and the launch file (its parameters rule,
# orientations, generator): what a learnt policy's checkpoint must have been trained for.
AGENT_SETTING = {'rule': 'com', 'orientations': 'yaw', 'candidates': 'extreme'}
# What the cell received and when (bpp_sim.input_trace): two sync runs are compared by it.
INPUT_TRACE = 'cell_inputs.jsonl'
MAX_DOMAIN_ID = 232   # the largest ROS_DOMAIN_ID whose DDS ports fit (UDP port arithmetic)
# Wall watchdog on the cell's final view after the feed ends: the arm's retreat and the render
# take simulated time, which a loaded machine stretches; the run does not wait forever.
FINAL_VIEW_TIMEOUT_S = 60.0
SIM_JOINT_STATE_TIMEOUT_S = 5.0


class GraphError(RuntimeError):
    """The graph could not run the episode to its end (a node died, a timeout, ...)."""


def executable(package: str, name: str) -> str:
    """Path of a package's console_script (what `ros2 run package name` runs)."""
    from ament_index_python.packages import get_package_prefix, PackageNotFoundError

    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise GraphError(f'package {package} is not installed; build the workspace '
                         f'(make setup) and source env.sh') from None
    path = Path(prefix) / 'lib' / package / name
    if not path.exists():
        raise GraphError(f'{path} does not exist; rebuild the workspace (make setup)')
    return str(path)


def write_params(path: Path, params: dict[str, dict]) -> None:
    """A ROS 2 parameters file ({node: {ros__parameters: {...}}}) as JSON, which is YAML."""
    doc = {node: {'ros__parameters': values} for node, values in params.items() if values}
    path.write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')


@dataclass
class NodeProcess:
    name: str
    command: list[str]
    log_path: Path
    process: subprocess.Popen | None = None

    def start(self, env: dict[str, str]) -> None:
        # Appended: a node restarted mid-episode keeps the log of its first life.
        log = open(self.log_path, 'a' if self.process is not None else 'w', encoding='utf-8')
        # A session of its own: a Ctrl-C in the terminal reaches only the supervisor, which
        # then stops the nodes in order.
        self.process = subprocess.Popen(self.command, env=env, stdout=log,
                                        stderr=subprocess.STDOUT, start_new_session=True)
        log.close()

    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def stop(self, timeout: float = 8.0) -> int | None:
        """SIGINT (rclpy shuts down cleanly), then SIGTERM, then SIGKILL."""
        p = self.process
        if p is None or p.poll() is not None:
            return None if p is None else p.returncode
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0),
                          (signal.SIGKILL, 3.0)):
            try:
                p.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                return p.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        return p.poll()

    def tail(self, lines: int = 12) -> str:
        try:
            text = self.log_path.read_text(encoding='utf-8', errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])


@dataclass
class EpisodeLog:
    """What the observer saw (filled from its subscriptions' callbacks)."""

    outcomes: list[dict] = field(default_factory=list)
    packing_state: dict[int, dict] = field(default_factory=dict)
    decision_ms: list[float] = field(default_factory=list)
    # (stamp s, heightmap m, container slot) of each decision's observations and of each
    # placement's belief.
    believed: list[tuple[float, np.ndarray, int]] = field(default_factory=list)
    observed: list[tuple[float, np.ndarray, int]] = field(default_factory=list)
    # Every container closed and replaced (bpp_msgs/ContainerChange), in order.
    changes: list[dict] = field(default_factory=list)
    placements: dict[str, dict] = field(default_factory=dict)
    clock: list[tuple[float, float]] = field(default_factory=list)    # (wall, sim) s
    cell_time: dict[str, str] = field(default_factory=dict)  # the cell's time diagnostics
    depth_times: list[float] = field(default_factory=list)
    depth_stamps: list[float] = field(default_factory=list)   # simulated s
    # (stamp s, {joint: position}) of every joint state: where the arm was at a stamp.
    joint_states: list[tuple[float, dict[str, float]]] = field(default_factory=list)
    # Per container slot: the newest depth image (by stamp) and camera info.
    last_depth: dict[int, object] = field(default_factory=dict)
    last_info: dict[int, object] = field(default_factory=dict)
    feed_ended: bool = False
    queue_seen: bool = False
    at_station: str | None = None          # the queue's head while it waits at the station
    decisions: dict[str, int] = field(default_factory=dict)   # Placements per box
    decision_wall: dict[str, float] = field(default_factory=dict)  # wall time of the first
    trajectories: int = 0


class Observer:
    """An rclpy node in this process: records the bag and fills an EpisodeLog."""

    def __init__(self, bag_path: Path | None, n_containers: int,
                 bag_image_period: float = 1.0) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                               ReliabilityPolicy)

        from bpp_agent.recording import BagRecorder
        from bpp_agent.topic_tools import message_class

        self.log = EpisodeLog()
        self.lock = threading.Lock()
        self.bag_lost: dict[str, int] = {}
        self.bag_error = ''
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node('bpp_demo_observer', context=self.context)
        self.bag = BagRecorder(bag_path) if bag_path is not None else None
        if self.bag is not None:
            self.bag.__enter__()
        self.image_period = bag_image_period
        self._last_image: dict[str, float] = {}
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        events = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        topics = dict(BAG_TOPICS)
        for k in range(n_containers):
            topics[f'/cell/container_{k}/depth/image'] = 'sensor_msgs/msg/Image'
            topics[f'/cell/container_{k}/depth/camera_info'] = 'sensor_msgs/msg/CameraInfo'
        self.subs = []
        for topic, type_name in topics.items():
            if topic == '/conveyor/queue':
                qos = latched
            elif topic == '/cell/container_change':
                qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            elif topic in ('/cell/placement_outcome', '/agent/rejected', '/agent/placement'):
                qos = events
            elif '/depth/' in topic:
                qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
            else:
                qos = qos_profile_sensor_data  # best effort matches every publisher
            cls = message_class(type_name)
            self.subs.append(self.node.create_subscription(
                cls, topic, lambda raw, t=topic, n=type_name: self._on_raw(t, n, raw), qos,
                raw=True))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass

    def _on_raw(self, topic: str, type_name: str, raw: bytes) -> None:
        from bpp_agent.topic_tools import decode

        now = time.time()
        is_depth = topic.endswith('/depth/image') or topic.endswith('/depth/camera_info')
        with self.lock:
            if self.bag is not None:
                if not is_depth or now - self._last_image.get(topic, -1e9) >= self.image_period:
                    self._last_image[topic] = now
                    self.bag.write(topic, type_name, raw, time.time_ns())
            self._digest(topic, decode(raw, type_name), now)

    def _digest(self, topic: str, msg, now: float) -> None:
        from bpp_arm.ros_time import to_seconds
        from bpp_sim.ros_conversions import image_msg_to_heightmap

        log = self.log
        if topic == '/cell/placement_outcome':
            log.outcomes.append({'id': msg.box_id, 'container': msg.container_id,
                                 'status': STATUS_NAMES[msg.status]
                                 if msg.status < len(STATUS_NAMES) else str(msg.status),
                                 'reason': msg.reason, 'wall_time': now,
                                 'sim_time': to_seconds(msg.header.stamp),
                                 'settled_pose': _pose_list(msg.settled_pose),
                                 'planned_pose': _pose_list(msg.planned_pose),
                                 'displacement': msg.displacement, 'tilt': msg.tilt})
        elif topic == '/cell/packing_state':
            log.packing_state[msg.container_id] = {
                'utilization': msg.utilization, 'arrived': msg.arrived,
                'boxes_placed': msg.boxes_placed,
                **{name: getattr(msg, name) for name in STATUS_NAMES}}
        elif topic == '/cell/container_change':
            log.changes.append({'slot': msg.slot, 'closed_id': msg.closed_id,
                                'boxes': msg.boxes, 'utilization': msg.utilization,
                                'new_id': msg.new_id, 'sim_time': to_seconds(msg.header.stamp),
                                'ready_at': to_seconds(msg.ready_at)})
        elif topic == '/conveyor/queue':
            log.queue_seen = True
            log.feed_ended = len(msg.boxes) == 0
            log.at_station = msg.boxes[0].id if msg.boxes and msg.at_pick_station else None
        elif topic == '/scaled_joint_trajectory_controller/joint_trajectory':
            log.trajectories += 1
        elif topic == '/agent/decision_ms':
            log.decision_ms.append(float(msg.data))
        elif topic == '/agent/heightmap/believed':
            log.believed.append((to_seconds(msg.header.stamp), image_msg_to_heightmap(msg),
                                 _slot(msg.header.frame_id)))
        elif topic == '/agent/heightmap/observed':
            log.observed.append((to_seconds(msg.header.stamp), image_msg_to_heightmap(msg),
                                 _slot(msg.header.frame_id)))
        elif topic == '/agent/placement':
            log.decisions[msg.box_id] = log.decisions.get(msg.box_id, 0) + 1
            log.decision_wall.setdefault(msg.box_id, now)
            log.placements[msg.box_id] = {
                'extents': [msg.extents.x, msg.extents.y, msg.extents.z],
                'container': msg.container_id}
        elif topic == '/clock':
            log.clock.append((now, to_seconds(msg.clock)))
        elif topic == '/diagnostics':
            for status in msg.status:
                if status.name == 'cell_node: time':
                    log.cell_time = {kv.key: kv.value for kv in status.values}
        elif topic.endswith('/depth/image'):
            log.depth_times.append(now)
            stamp = to_seconds(msg.header.stamp)
            slot = _slot(topic.split('/')[2])
            # The newest view by its stamp (a waiting cell re-sends older images).
            newest = log.last_depth.get(slot)
            if newest is None or stamp >= to_seconds(newest.header.stamp):
                log.last_depth[slot] = msg
            log.depth_stamps.append(stamp)
        elif topic == '/joint_states':
            log.joint_states.append((to_seconds(msg.header.stamp),
                                     dict(zip(msg.name, msg.position))))
        elif topic.endswith('/depth/camera_info'):
            log.last_info[_slot(topic.split('/')[2])] = msg

    def wait_for_publishers(self, topics: tuple[str, ...], timeout_s: float,
                            give_up=lambda: False) -> bool:
        """Wait until every topic has a publisher (False after timeout_s or give_up())."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not give_up():
            if all(self.node.count_publishers(t) > 0 for t in topics):
                time.sleep(0.5)  # discovery done; let the endpoints match
                return True
            time.sleep(0.2)
        return False

    def snapshot(self) -> EpisodeLog:
        with self.lock:
            return self.log

    def close(self) -> dict[str, int]:
        """Stop; the bag's message counts per topic (what it lost is in bag_lost, bag_error)."""
        counts = {}
        with self.lock:
            if self.bag is not None:
                self.bag.close()
                counts = dict(self.bag.counts)
                self.bag_lost, self.bag_error = dict(self.bag.lost), self.bag.error
                self.bag = None
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()
        self.thread.join(timeout=3.0)
        return counts


def _slot(frame: str) -> int:
    """The container slot of a frame or topic part named container_<k> (0 otherwise)."""
    head, _, tail = frame.rpartition('container_')
    return int(tail) if head == '' and tail.isdigit() else 0


def _pose_list(pose) -> list[float]:
    p, q = pose.position, pose.orientation
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]


class GraphHandle:
    """What a fault injector may do to a running graph: watch the episode, stop and restart
    nodes, set their parameters, publish on their topics (through the observer's node)."""

    def __init__(self, procs: list[NodeProcess], observer: 'Observer', env: dict[str, str],
                 out: Path) -> None:
        self.procs = {p.name: p for p in procs}
        self.observer = observer
        self.env = env
        self.out = out
        self.expected_exits: set[str] = set()   # nodes the injector stops on purpose
        self.notes: list[str] = []              # what it did, for the record
        self.stop_requested = threading.Event()

    def note(self, text: str) -> None:
        self.notes.append(text)

    def wait_for(self, predicate, timeout: float, period: float = 0.05) -> bool:
        """Wait until predicate(EpisodeLog) holds (False after timeout wall s)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self.stop_requested.is_set():
            with self.observer.lock:
                if predicate(self.observer.log):
                    return True
            time.sleep(period)
        return False

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        self.expected_exits.add(name)
        p = self.procs[name].process
        if p is not None and p.poll() is None:
            p.send_signal(sig)
            p.wait(10)
        self.note(f'killed {name} ({signal.Signals(sig).name})')

    def restart(self, name: str, delay: float = 1.0) -> None:
        """Kill a node and start it again after delay wall seconds."""
        self.kill(name)
        time.sleep(delay)
        self.procs[name].start(self.env)
        self.expected_exits.discard(name)
        self.note(f'restarted {name} after {delay:g} s')

    def set_parameters(self, node: str, values: dict[str, object],
                       timeout: float = 10.0) -> None:
        """Set parameters of a running node through its standard set_parameters service."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        client = self.observer.node.create_client(SetParameters, f'/{node}/set_parameters')
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise GraphError(f'/{node}/set_parameters is not available')
            request = SetParameters.Request(parameters=[
                Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
            future = client.call_async(request)
            deadline = time.monotonic() + timeout
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            if not future.done():
                raise GraphError(f'/{node}/set_parameters did not answer in {timeout:g} s')
        finally:
            self.observer.node.destroy_client(client)
        self.note(f'set {node} {values}')

    def publisher(self, msg_type, topic: str, qos=10):
        return self.observer.node.create_publisher(msg_type, topic, qos)


@dataclass
class DemoConfig:
    out_dir: Path
    sequence_file: Path
    policy: str = CELL_POLICY   # what bpp demo runs without --policy
    checkpoint: str = ''
    domain_id: int | None = None
    timeout_s: float = 1200.0
    record_bag: bool = True
    bag_image_period: float = 1.0
    # 'sync' (reproducible), 'max' or a number of simulated seconds per wall second.
    time_scale: str = 'sync'
    # Depth images besides the one per decision (simulated Hz); None: 0, or 6 when watching
    # at a numeric time scale.
    depth_rate: float | None = None
    stop_on_no_fit: bool = False       # True: the literature's protocol
    max_consecutive_no_fit: int = 10   # go on past no-fit boxes until this many in a row
    container_size: tuple[float, float, float] = (1.2, 0.8, 0.8)
    n_containers: int = 1
    # When a container is closed and replaced (bpp_agent.container_changes.ChangeRule): on a
    # parcel that fits in no container, after this many parcels it took none of, at this fill.
    change_on_no_fit: bool = False
    change_idle_arrivals: int = 0
    change_fill_level: float = 0.0
    cell_size: float = 0.01
    extra_params: dict[str, dict] = field(default_factory=dict)
    # Replace a node's command (tests: a stand-in node); the params file is appended.
    commands: dict[str, list[str]] = field(default_factory=dict)
    # Wall seconds without a new outcome (the feed not ended) before the run is given up as
    # stalled, naming the last outcome (a watchdog: the graph is alive but stuck).
    stall_timeout_s: float = 180.0
    # Called in a thread of its own once every node runs, with a GraphHandle (fault injection).
    injector: object = None
    bag_dir: Path | None = None    # where the bag goes (default out_dir/bag)


def node_params(cfg: DemoConfig) -> dict[str, dict]:
    from bpp_sim.sim_time import TimeMode

    container = [float(v) for v in cfg.container_size]
    mode = TimeMode.parse(cfg.time_scale)
    depth_rate = cfg.depth_rate if cfg.depth_rate is not None else (
        0.0 if mode.free_running else 6.0)
    # The cell owns the clock (/clock); every other node follows it.
    sim = {'use_sim_time': True}
    params = {
        'cell_node': {'container_size': container, 'time_scale': str(mode),
                      'n_containers': int(cfg.n_containers),
                      'depth_rate': float(depth_rate),
                      'input_trace': str(Path(cfg.out_dir).resolve() / INPUT_TRACE)},
        # Its wall-clock watchdog on joint states asks only whether the cell is alive: 5 s,
        # since a starved simulator can pause that long (2 s, the lab default, failed a first
        # goal on an overloaded machine).
        'arm_node': {**sim, 'n_containers': int(cfg.n_containers), 'container_size': container,
                     'joint_state_timeout': SIM_JOINT_STATE_TIMEOUT_S},
        'agent_node': {**sim, 'policy': cfg.policy, 'checkpoint': cfg.checkpoint,
                       'container_size': container, 'cell_size': float(cfg.cell_size),
                       'n_containers': int(cfg.n_containers),
                       'change_on_no_fit': bool(cfg.change_on_no_fit),
                       'change_idle_arrivals': int(cfg.change_idle_arrivals),
                       'change_fill_level': float(cfg.change_fill_level),
                       'rule': AGENT_SETTING['rule'],
                       'orientations': AGENT_SETTING['orientations'],
                       'generator': AGENT_SETTING['candidates']},
        'conveyor_node': {**sim, 'sequence_file': str(cfg.sequence_file),
                          'stop_on_no_fit': bool(cfg.stop_on_no_fit),
                          'max_consecutive_no_fit': int(cfg.max_consecutive_no_fit)},
    }
    for node, values in cfg.extra_params.items():
        params.setdefault(node, {}).update(values)
    return params


def run_graph(cfg: DemoConfig, progress=print) -> dict:
    """Start the four nodes, run the episode to its end, stop them; returns the summary dict
    (also written to out_dir/summary.json with the placements, PNGs and the bag)."""
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'logs').mkdir(exist_ok=True)
    domain = cfg.domain_id if cfg.domain_id is not None else 120 + os.getpid() % 80
    if not 0 <= domain <= MAX_DOMAIN_ID:
        # Fast DDS derives its ports from the domain: past 232 they overflow and every node
        # fails at start with an RTPS error.
        raise GraphError(f'ROS_DOMAIN_ID {domain} is out of range: use 0 to {MAX_DOMAIN_ID}')
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                'PYTHONUNBUFFERED': '1'})
    # The observer joins the same domain (rclpy reads it at init).
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    # A sequence file that cannot be read is an error before any node starts (bad boxes in a
    # readable file are the cell's to reject and count).
    from bpp_sim.conveyor_node import load_feed
    from bpp_sim.packing.sequence import SequenceError
    try:
        load_feed(str(cfg.sequence_file), '', 0, cfg.cell_size)
    except SequenceError as exc:
        raise GraphError(str(exc)) from None
    params_file = out / 'params.yaml'
    write_params(params_file, node_params(cfg))
    procs = []
    for name, (pkg, exe) in NODES.items():
        command = cfg.commands.get(name) or [executable(pkg, exe)]
        procs.append(NodeProcess(name, command + ['--ros-args', '--params-file',
                                                  str(params_file)],
                                 out / 'logs' / f'{name}.log'))
    bag_path = (Path(cfg.bag_dir) if cfg.bag_dir else out / 'bag') if cfg.record_bag else None
    if bag_path is not None and bag_path.exists():
        import shutil
        shutil.rmtree(bag_path)
    observer = Observer(bag_path, n_containers=cfg.n_containers,
                        bag_image_period=cfg.bag_image_period)
    start = time.monotonic()
    failure = None
    # SIGTERM (a supervisor, `kill`) stops the graph as Ctrl-C does: the nodes are stopped and
    # the record written, never left running.
    previous_term = _raise_on_sigterm()
    try:
        for p in procs[:-1]:
            p.start(env)
        # The feed starts once the observer has found the others, so the bag and the record
        # miss nothing of the first box.
        observer.wait_for_publishers(('/agent/placement', '/cell/placement_outcome',
                                      '/joint_states'), timeout_s=60.0,
                                     give_up=lambda: any(p.returncode() is not None
                                                         for p in procs[:-1]))
        procs[-1].start(env)
        progress(f'demo: started {", ".join(p.name for p in procs)} '
                 f'(ROS_DOMAIN_ID={domain}, logs in {out / "logs"})')
        handle = GraphHandle(procs, observer, env, out)
        injector = None
        if cfg.injector is not None:
            injector = threading.Thread(target=_run_injector, args=(cfg.injector, handle),
                                        daemon=True)
            injector.start()
        failure = _wait_episode(procs, observer, cfg.timeout_s, start, progress, handle,
                                cfg.stall_timeout_s)
    except KeyboardInterrupt:
        failure = 'interrupted'
    finally:
        if cfg.injector is not None and 'handle' in locals():
            handle.stop_requested.set()
            if injector is not None:
                injector.join(timeout=15.0)
        codes = {p.name: p.stop() for p in reversed(procs)}
        bag_counts = observer.close()
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)
    wall = time.monotonic() - start
    summary = summarise(observer.log, cfg, wall, domain)
    summary['bag_messages'] = bag_counts
    if cfg.injector is not None and 'handle' in locals():
        summary['injected'] = handle.notes
    summary['bag_lost'] = observer.bag_lost
    summary['bag_error'] = observer.bag_error
    if observer.bag_error:
        progress(f'demo: the bag lost {sum(observer.bag_lost.values())} message(s): '
                 f'{observer.bag_error}')
    summary['exit_codes'] = codes
    summary['failure'] = failure
    write_outputs(out, observer.log, summary, cfg)
    if failure == 'interrupted':
        raise KeyboardInterrupt   # the caller stops too (a bench does not go on)
    if failure is not None:
        raise GraphError(failure)
    return summary


def _raise_on_sigterm():
    """SIGTERM raises KeyboardInterrupt from here on; the previous handler (None off the main
    thread, where signals cannot be handled)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


def _run_injector(injector, handle: GraphHandle) -> None:
    try:
        injector(handle)
    except Exception as exc:   # the record says so; the episode is left to end by itself
        handle.note(f'injector failed: {type(exc).__name__}: {exc}')


def _wait_episode(procs: list[NodeProcess], observer: Observer, timeout_s: float,
                  start: float, progress, handle: GraphHandle | None = None,
                  stall_timeout_s: float = math.inf) -> str | None:
    reported = 0
    done_at = None
    last_change = time.monotonic()
    while True:
        for p in procs:
            if handle is not None and p.name in handle.expected_exits:
                continue
            rc = p.returncode()
            if rc is not None:
                return (f'{p.name} exited with code {rc} before the episode ended; the end '
                        f'of its log ({p.log_path}):\n{p.tail()}')
        log = observer.snapshot()
        with observer.lock:
            n = len(log.outcomes)
            arrived = max((s['arrived'] for s in log.packing_state.values()), default=0)
            ended = log.feed_ended
            for o in log.outcomes[reported:]:
                why = f' ({o["reason"]})' if o['reason'] else ''
                progress(f'demo: {o["id"]}: {o["status"]}{why}')
            if n != reported:
                last_change = time.monotonic()
            reported = n
            last = log.outcomes[-1]['id'] if log.outcomes else 'none yet'
            waiting = log.at_station
        if ended and n >= arrived:
            # Let the last packing state and the cell's final view of the container arrive
            # (an image stamped after the last outcome), 10 s at most.
            done_at = done_at or time.monotonic()
            with observer.lock:
                last = max((o.get('sim_time', 0.0) for o in log.outcomes), default=0.0)
                seen = max(log.depth_stamps, default=-1.0) > last
            waited = time.monotonic() - done_at
            if waited > 1.5 and seen:
                return None
            if waited > FINAL_VIEW_TIMEOUT_S:
                progress(f'demo: no image of the container after the last outcome within '
                         f'{FINAL_VIEW_TIMEOUT_S:.0f} s (wall); the record\'s last view is '
                         f'older than the last placement')
                return None
        if time.monotonic() - start > timeout_s:
            return f'the episode did not end within {timeout_s:.0f} s ({n} outcomes so far)'
        if not ended and time.monotonic() - last_change > stall_timeout_s:
            return (f'stalled: no outcome for {stall_timeout_s:.0f} s (wall); the last was '
                    f'{last}, {waiting or "no box"} waits at the station; see the nodes\' '
                    f'logs')
        time.sleep(0.2)


def height_errors_mm(believed: list[tuple[float, np.ndarray, int]],
                     observed: list[tuple[float, np.ndarray, int]],
                     final: dict[int, np.ndarray]) -> list[float]:
    """Mean |believed - observed| (mm) per placement: the belief after a box (stamped at its
    decision) against the first observation of its container stamped after it (the next
    decision's, a no-fit one included), else that container's final one."""
    errors = []
    in_order = sorted(observed, key=lambda x: x[0])
    for stamp, belief, slot in believed:
        after = next((o for t, o, k in in_order if t > stamp and k == slot), final.get(slot))
        if after is not None and after.shape == belief.shape:
            errors.append(float(np.mean(np.abs(belief - after)) * 1e3))
    return errors


def final_view_lag(log: EpisodeLog, slot: int = 0) -> float | None:
    """Simulated seconds by which a container's last depth image predates the last outcome
    (None: the image is newer, or there is no outcome or no image)."""
    from bpp_arm.ros_time import to_seconds

    if slot not in log.last_depth or not log.outcomes:
        return None
    last = max(o.get('sim_time', 0.0) for o in log.outcomes)
    stamp = to_seconds(log.last_depth[slot].header.stamp)
    return None if stamp > last else last - stamp


def final_heightmap(log: EpisodeLog, cfg: DemoConfig, slot: int = 0) -> np.ndarray | None:
    """The observed heightmap (m) of a container from its last depth image of the run."""
    if slot not in log.last_depth or slot not in log.last_info:
        return None
    from bpp_agent.agent_node import pose_matrix, sim_camera_poses
    from bpp_sim.packing.container import ContainerSpec
    from bpp_sim.physics.heightmap import heightmap_from_depth
    from bpp_sim.ros_conversions import image_msg_to_depth, intrinsics_from_camera_info

    spec = ContainerSpec.from_metres(tuple(cfg.container_size), cfg.cell_size)
    obs = heightmap_from_depth(image_msg_to_depth(log.last_depth[slot]),
                               intrinsics_from_camera_info(log.last_info[slot]),
                               pose_matrix(sim_camera_poses(cfg.container_size, 1)),
                               spec.shape, cfg.cell_size,
                               spec.height * cfg.cell_size)
    return obs.heights


def container_id_at(log: EpisodeLog, slot: int, sim_time: float) -> int:
    """The id of the container that stood in `slot` at sim_time (ids grow with each change;
    a parcel's outcome comes before its container's change, which waits for it to settle)."""
    current = slot
    for change in sorted(log.changes, key=lambda c: c['sim_time']):
        if change['slot'] == slot and change['sim_time'] < sim_time:
            current = change['new_id']
    return int(current)


def containers_record(log: EpisodeLog, n_containers: int) -> dict:
    """The containers the episode used: each one closed (in closing order) and each one still
    open that holds a parcel, with its id, slot, parcels and utilization; the mean utilization
    of the closed ones and of all used ones, and closed containers per 1,000 parcels packed
    into them."""
    closed = [{'container': c['closed_id'], 'slot': c['slot'], 'boxes': c['boxes'],
               'utilization': c['utilization']} for c in log.changes]
    end = max([o.get('sim_time', 0.0) for o in log.outcomes]
              + [c['sim_time'] for c in log.changes], default=0.0) + 1.0
    still_open = [{'container': container_id_at(log, k, end), 'slot': k,
                   'boxes': int(state.get('boxes_placed', 0)),
                   'utilization': float(state['utilization'])}
                  for k, state in sorted(log.packing_state.items())
                  if k < n_containers and state.get('boxes_placed', 0)]
    used = closed + still_open
    in_closed = sum(c['boxes'] for c in closed)
    return {'closed_containers': closed, 'open_containers': still_open,
            'containers_used': len(used), 'containers_closed': len(closed),
            'closed_utilization_mean': float(np.mean([c['utilization'] for c in closed]))
            if closed else None,
            'used_utilization_mean': float(np.mean([c['utilization'] for c in used]))
            if used else None,
            # The steady rate, free of the partly filled containers at the end (as bpp eval).
            'closed_per_1000_parcels': 1000.0 * len(closed) / in_closed if in_closed else None}


def summarise(log: EpisodeLog, cfg: DemoConfig, wall_s: float, domain: int) -> dict:
    from bpp_sim.packing import sequence as seqio

    seq = seqio.load(cfg.sequence_file) if cfg.sequence_file.suffix != '.json' else None
    n_seq = len(seq.boxes) if seq is not None else len(
        json.loads(cfg.sequence_file.read_text())['boxes'])
    fill = sequence_fill(cfg)
    counts = {name: sum(o['status'] == name for o in log.outcomes) for name in STATUS_NAMES}
    ids = [o['id'] for o in log.outcomes]
    state = log.packing_state.get(0, {})
    arrived = int(state.get('arrived', len(ids)))
    placed_times = sorted(o['wall_time'] for o in log.outcomes)
    cycles = np.diff(placed_times) if len(placed_times) > 1 else np.zeros(0)
    sim_times = sorted(o.get('sim_time', 0.0) for o in log.outcomes)
    sim_cycles = np.diff(sim_times) if len(sim_times) > 1 else np.zeros(0)
    finals = {k: final_heightmap(log, cfg, k) for k in range(cfg.n_containers)}
    errors = height_errors_mm(log.believed, log.observed,
                              {k: f for k, f in finals.items() if f is not None})
    containers = containers_record(log, cfg.n_containers)
    # Packed volume over the volume of the containers used (the packing env's utilization);
    # with one container never changed, its PackingState's.
    utilization = containers['used_utilization_mean'] if cfg.n_containers > 1 or \
        log.changes else float(state.get('utilization', math.nan))
    if utilization is None:
        utilization = 0.0
    rtf = None
    if len(log.clock) > 1:
        (w0, s0), (w1, s1) = log.clock[0], log.clock[-1]
        rtf = (s1 - s0) / (w1 - w0) if w1 > w0 else None
    depth_hz = None
    if len(log.depth_times) > 1:
        depth_hz = (len(log.depth_times) - 1) / (log.depth_times[-1] - log.depth_times[0])
    # The arm's contacts (links with a container, a filed parcel, the conveyor, the
    # pedestal): per box from the outcomes' reasons, in all from the cell's diagnostics (which
    # also count those after a box's outcome went out, e.g. in its retreat).
    by_box = {}
    for o in log.outcomes:
        m = re.search(r'arm contacts (\d+): (.*)', o.get('reason') or '')
        if m:
            by_box[o['id']] = {'contacts': int(m.group(1)), 'pairs': m.group(2)}
    arm_contacts = max(int(_float_or_none(log.cell_time.get('arm_contacts')) or 0),
                       sum(v['contacts'] for v in by_box.values()))
    return {
        'policy': cfg.policy,
        'sequence': str(cfg.sequence_file),
        'sequence_boxes': n_seq,
        'arrived': arrived,
        'placed': counts['placed'],
        'rejected': counts['rejected_no_fit'] + counts['rejected_invalid'],
        'rejected_no_fit': counts['rejected_no_fit'],
        'rejected_invalid': counts['rejected_invalid'],
        'fallen': counts['fell'],
        'toppled': counts['toppled'],
        'arm_failed': counts['arm_failed'],
        'arm_failed_collision': sum(1 for o in log.outcomes if o['status'] == 'arm_failed'
                                    and 'collides' in (o.get('reason') or '')),
        'arm_contacts': arm_contacts,
        'arm_contacts_by_box': by_box,
        'not_arrived': n_seq - arrived,
        'outcomes': len(ids),
        'all_accounted': len(ids) == arrived == len(set(ids)),
        'utilization': utilization,
        'sequence_fill': fill,
        # A stream of several containers' worth: the optimum fills each container used.
        'utilization_of_optimum': utilization / min(fill, 1.0) if fill else None,
        'containers_optimum': math.ceil(fill - 1e-9) if fill else None,
        'n_containers': cfg.n_containers,
        **containers,
        'reject_lane': counts['rejected_no_fit'],
        # Simulated seconds between consecutive outcomes (the cell's cycle), and wall seconds.
        'cycle_time_s_mean': float(np.mean(sim_cycles)) if len(sim_cycles) else None,
        'cycle_wall_s_mean': float(np.mean(cycles)) if len(cycles) else None,
        'time_mode': log.cell_time.get('time_mode', cfg.time_scale),
        'realtime_factor_arm_moving': _float_or_none(
            log.cell_time.get('realtime_factor_arm_moving')),
        'decision_images_with_arm': _float_or_none(
            log.cell_time.get('decision_images_with_arm')),
        'decision_ms_median': float(np.median(log.decision_ms)) if log.decision_ms else None,
        'height_error_mm_mean': float(np.mean(errors)) if errors else None,
        'realtime_factor': rtf,
        'depth_rate_hz': depth_hz,
        'wall_time_s': wall_s,
        'ros_domain_id': domain,
        'packing_state': state if cfg.n_containers == 1 else {
            str(k): v for k, v in sorted(log.packing_state.items())},
    }


def arm_in_view_at_images(log: EpisodeLog, n_containers: int = 1, max_gap: float = 0.011
                          ) -> tuple[list[float], list[float]]:
    """(checked, in view): stamps of the depth images the run published that could be
    checked, and of those taken while, by the joint states, the arm stood in a camera's view
    (bpp_sim.physics.Cell.arm_in_view with the arm at the latest joint state stamped at or
    before the image, at most max_gap s before it: the observer's best-effort subscription may
    miss some). An independent check of the cell's rule."""
    from bpp_sim.physics.cell import Cell, CellConfig

    states = sorted(log.joint_states, key=lambda x: x[0])
    times = np.array([t for t, _ in states])
    cell = Cell(CellConfig(with_arm=True, n_containers=n_containers))
    try:
        names = cell.arm_joint_names
        checked, bad = [], []
        for stamp in sorted(set(log.depth_stamps)):
            i = int(np.searchsorted(times, stamp + 1e-9, side='right')) - 1
            if i < 0 or stamp - times[i] > max_gap:
                continue
            joints = states[i][1]
            cell.arm.reset_joints(np.array([joints[n] for n in names]))
            checked.append(stamp)
            if any(cell.arm_in_view(k) for k in range(n_containers)):
                bad.append(stamp)
        return checked, bad
    finally:
        cell.close()


def _float_or_none(text: str | None) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def sequence_fill(cfg: DemoConfig) -> float | None:
    """The sequence's volume over the container's (1.0 for a cut of the container): the best
    utilization it allows. Bad boxes count for nothing."""
    sizes = box_sizes(cfg.sequence_file)
    volume = sum(s[0] * s[1] * s[2] for s in sizes.values()
                 if len(s) == 3 and all(math.isfinite(v) and v > 0 for v in s))
    container = cfg.container_size[0] * cfg.container_size[1] * cfg.container_size[2]
    return volume / container if container > 0 and volume > 0 else None


def box_sizes(sequence_file: Path) -> dict[str, list[float]]:
    """id -> size (m) of the boxes in a sequence file. A later box under an id already seen
    is the cell's duplicate (rejected, recorded as id#2...): the first keeps the id."""
    from bpp_sim.conveyor_node import load_feed

    try:
        feed = load_feed(str(sequence_file), '', 0, 0.01)
    except Exception:  # the summary must not be lost over the record
        return {}
    sizes: dict[str, list[float]] = {}
    for b in feed:
        sizes.setdefault(b['id'], b['size'])
    return sizes


def settled_extents(size: list[float], quat_xyzw: list[float]) -> list[float]:
    """Axis-aligned extents of a box of `size` at an orientation."""
    from bpp_sim.physics.transforms import world_extents

    return world_extents(np.asarray([size], float), np.asarray([quat_xyzw], float))[0].tolist()


def placements_record(log: EpisodeLog, cfg: DemoConfig, summary: dict,
                      sizes: dict[str, list[float]] | None = None) -> dict:
    """The episode in the pack format (metres): placements with min corner and extents for
    boxes that settled upright inside; fallen / toppled with their pose; unplaced ids.
    Extents come from the box sizes and the settled orientation (else the agent's Placement)."""
    sizes = box_sizes(cfg.sequence_file) if sizes is None else sizes
    placements, lists = [], {'unplaced': [], 'fallen': [], 'toppled': [], 'arm_failed': []}
    for o in log.outcomes:
        pose = o['settled_pose']
        if o['status'] == 'placed':
            if o['id'] in sizes and len(sizes[o['id']]) == 3:
                ext = settled_extents(sizes[o['id']], pose[3:])
            else:
                ext = log.placements.get(o['id'], {}).get('extents', [0.0, 0.0, 0.0])
            container = container_id_at(log, o['container'], o.get('sim_time', 0.0))
            placements.append({'id': o['id'], 'container': container,
                               'position': [round(pose[i] - ext[i] / 2, 6) for i in range(3)],
                               'size': [round(e, 6) for e in ext]})
        elif o['status'] in ('fell', 'toppled'):
            lists['fallen' if o['status'] == 'fell' else 'toppled'].append(
                {'id': o['id'], 'pose': pose})
        elif o['status'] == 'arm_failed':
            lists['arm_failed'].append({'id': o['id'], 'reason': o['reason']})
        else:
            lists['unplaced'].append(o['id'])
    return {'container': {'size': list(cfg.container_size)}, 'unit': 'm',
            'placements': placements, **lists, 'utilization': summary['utilization']}


def write_outputs(out: Path, log: EpisodeLog, summary: dict, cfg: DemoConfig) -> None:
    (out / 'summary.json').write_text(json.dumps(summary, indent=1, default=float) + '\n')
    (out / 'placements.json').write_text(
        json.dumps(placements_record(log, cfg, summary), indent=1) + '\n')
    (out / 'outcomes.json').write_text(json.dumps(log.outcomes, indent=1) + '\n')
    try:
        save_pngs(out, log, cfg)
    except Exception as exc:  # pictures are a by-product: never lose the summary over them
        summary['png_error'] = str(exc)


def save_pngs(out: Path, log: EpisodeLog, cfg: DemoConfig) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from bpp_sim.ros_conversions import image_msg_to_depth

    rows = []
    for k in range(cfg.n_containers):
        panels = []
        name = f'container_{k}: ' if cfg.n_containers > 1 else ''
        final = final_heightmap(log, cfg, k)
        if final is not None:
            panels.append((f'{name}observed at the end (m)', final))
        beliefs = [b for _, b, slot in log.believed if slot == k]
        if beliefs:
            panels.append((f'{name}believed after its last placement (m)', beliefs[-1]))
        if k in log.last_depth:
            panels.append((f'{name}last depth image (m)', image_msg_to_depth(log.last_depth[k])))
        if panels:
            rows.append(panels)
    if not rows:
        return
    cols = max(len(r) for r in rows)
    fig, axes = plt.subplots(len(rows), cols, figsize=(5 * cols, 4 * len(rows)), squeeze=False)
    for ax in axes.ravel():
        ax.axis('off')
    for ax, (title, img) in ((axes[r, c], panel) for r, row in enumerate(rows)
                             for c, panel in enumerate(row)):
        ax.axis('on')
        im = ax.imshow(img, cmap='viridis')
        ax.set_title(title)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    fig.savefig(out / 'final.png', dpi=80)
    plt.close(fig)
