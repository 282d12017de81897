"""The node graph's plain pieces, without a ROS graph: box checks, trajectory tracking, the
conveyor's feed, the supervisor's figures."""

from __future__ import annotations

import json
import math

from builtin_interfaces.msg import Duration
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from bpp_agent.agent_node import pose_matrix
from bpp_agent.graph import EpisodeLog, height_errors_mm, placements_record, DemoConfig
from bpp_sim.cell_runtime import check_box, TrajectoryTracker
from bpp_sim.ros_conversions import joint_path
from bpp_sim.conveyor_node import box_msg, load_feed
from domains import domain

CONTAINER = (1.2, 0.8, 0.8)
NAMES = ['a', 'b']


@pytest.mark.parametrize('size, mass, words', [
    ((0.2, 0.0, 0.2), 0.0, 'positive'),
    ((0.2, -0.1, 0.2), 0.0, 'positive'),
    ((0.2, math.nan, 0.2), 0.0, 'not finite'),
    ((1.3, 0.9, 0.2), 0.0, 'larger than every container'),
    ((0.3, 0.3, 0.9), 0.0, 'larger than every container'),
    ((0.3, 0.3, 0.3), -1.0, 'mass'),
])
def test_check_box_names_what_is_wrong(size, mass, words):
    assert words in check_box('x', size, mass, CONTAINER, set())


def test_check_box_accepts_a_turned_box_and_refuses_a_known_id():
    assert check_box('x', (0.7, 1.1, 0.3), 1.0, CONTAINER, set()) == ''
    assert 'already' in check_box('x', (0.3, 0.3, 0.3), 1.0, CONTAINER, {'x'})
    assert 'empty id' in check_box('', (0.3, 0.3, 0.3), 1.0, CONTAINER, set())


def _trajectory(names, times, positions, velocities=None) -> JointTrajectory:
    msg = JointTrajectory(joint_names=list(names))
    for i, t in enumerate(times):
        point = JointTrajectoryPoint(positions=list(positions[i]))
        if velocities is not None:
            point.velocities = list(velocities[i])
        point.time_from_start = Duration(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
        msg.points.append(point)
    return msg


def test_tracker_follows_by_joint_name_from_the_current_position():
    tracker = TrajectoryTracker(NAMES)
    # Names in the other order: b first.
    msg = _trajectory(['b', 'a'], [1.0, 2.0], [[10.0, 1.0], [20.0, 2.0]])
    assert tracker.load(joint_path(msg), now=5.0, current=np.array([0.0, 0.0])) == ''
    q, _ = tracker.target(5.0)
    assert q == pytest.approx([0.0, 0.0])
    q, _ = tracker.target(5.5)   # halfway from the current position to the first point
    assert q == pytest.approx([0.5, 5.0])
    q, qd = tracker.target(9.0)  # held at the end, at rest
    assert q == pytest.approx([2.0, 20.0]) and qd == pytest.approx([0.0, 0.0])


@pytest.mark.parametrize('names, times, positions, words', [
    (['a'], [1.0], [[1.0]], 'joint_names'),
    (['a', 'b'], [1.0, 1.0], [[1.0, 1.0], [2.0, 2.0]], 'increase'),
    (['a', 'b'], [1.0], [[1.0]], 'position for every joint'),
    (['a', 'b'], [], [], 'no points'),
])
def test_tracker_refuses_what_the_ur_controller_refuses(names, times, positions, words):
    path = joint_path(_trajectory(names, times, positions))
    assert words in TrajectoryTracker(NAMES).load(path, 0.0, np.zeros(2))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       st.floats(0.0, 3.0))
def test_tracker_targets_stay_between_the_points(values, now):
    tracker = TrajectoryTracker(['a'])
    msg = _trajectory(['a'], [0.5, 1.5, 2.5], [[v] for v in values])
    tracker.load(joint_path(msg), 0.0, np.array([values[0]]))
    q, _ = tracker.target(now)
    assert min(values) - 1e-9 <= q[0] <= max(values) + 1e-9


def test_feed_keeps_bad_boxes_for_the_cell_to_reject(tmp_path):
    path = tmp_path / 'seq.json'
    path.write_text(json.dumps({'container': {'size': [1.2, 0.8, 0.8]}, 'unit': 'm', 'boxes': [
        {'id': 'ok', 'size': [0.2, 0.3, 0.4]},
        {'id': 'neg', 'size': [0.2, -0.3, 0.4]},
        {'id': 'text', 'size': ['x', 0.3, 0.4]},
        {'size': [0.2, 0.3]},
    ]}))
    feed = load_feed(str(path), 'metric-cut', 0, 0.01)
    assert [f['id'] for f in feed] == ['ok', 'neg', 'text', 'b3']
    assert math.isnan(feed[2]['size'][0])
    msg = box_msg(feed[3])
    assert math.isnan(msg.size.z)  # a missing side reaches the cell as NaN, and is rejected


def test_feed_converts_cells_to_metres(tmp_path):
    path = tmp_path / 'seq.json'
    path.write_text(json.dumps({'container': {'size': [10, 10, 10]},
                                'boxes': [{'id': 'a', 'size': [2, 3, 4]}]}))
    assert load_feed(str(path), '', 0, 0.05)[0]['size'] == pytest.approx([0.1, 0.15, 0.2])


def test_generated_feed_is_repeatable():
    a = load_feed(None, 'metric-cut', 3, 0.01)
    assert a == load_feed(None, 'metric-cut', 3, 0.01) and len(a) > 10


def test_height_error_pairs_each_belief_with_the_next_observation():
    observed = [(1.0, np.zeros((2, 2)), 0), (2.0, np.full((2, 2), 0.1), 0)]
    believed = [(1.0, np.full((2, 2), 0.102), 0), (2.0, np.full((2, 2), 0.2), 0)]
    errors = height_errors_mm(believed, observed, final={0: np.full((2, 2), 0.19)})
    assert errors == pytest.approx([2.0, 10.0])


def test_height_error_pairs_a_belief_with_its_own_container():
    # Two containers observed at each decision: a belief in container 1 against container 1.
    observed = [(2.0, np.full((2, 2), 0.5), 0), (2.0, np.full((2, 2), 0.1), 1)]
    believed = [(1.0, np.full((2, 2), 0.103), 1)]
    assert height_errors_mm(believed, observed, final={}) == pytest.approx([3.0])


def test_height_error_skips_nothing_after_a_no_fit_decision():
    # Decisions at 1 (placed), 2 (no fit: observed, no belief), 3 (placed).
    observed = [(1.0, np.zeros((2, 2)), 0), (2.0, np.full((2, 2), 0.1), 0),
                (3.0, np.full((2, 2), 0.1), 0)]
    believed = [(1.0, np.full((2, 2), 0.101), 0), (3.0, np.full((2, 2), 0.3), 0)]
    errors = height_errors_mm(believed, observed, final={0: np.full((2, 2), 0.29)})
    assert errors == pytest.approx([1.0, 10.0])


def test_fresh_after_is_the_settle_margin_past_the_outcome_or_past_now():
    from bpp_agent.agent_node import fresh_after

    # Simulated cell: by the outcome's stamp, whatever the node's clock reads when the arm's
    # result comes (a loaded machine makes it late).
    assert fresh_after(now=12.0, outcome_stamp=10.0, settle_margin=0.3) == pytest.approx(10.3)
    assert fresh_after(now=10.1, outcome_stamp=10.0, settle_margin=0.3) == pytest.approx(10.3)
    # A lab cell without outcomes: from when the arm was done.
    assert fresh_after(now=5.0, outcome_stamp=None, settle_margin=0.3) == pytest.approx(5.3)


def test_camera_pose_matrix_of_the_simulated_camera():
    t = pose_matrix([0.6, 0.4, 4.0, 1.0, 0.0, 0.0, 0.0])
    assert t[:3, :3] @ [0, 0, 1] == pytest.approx([0, 0, -1])   # optical z looks down
    assert t[:3, 3] == pytest.approx([0.6, 0.4, 4.0])
    with pytest.raises(ValueError, match='zero'):
        pose_matrix([0, 0, 0, 0, 0, 0, 0])


def test_placements_record_lists_every_outcome(tmp_path):
    log = EpisodeLog()
    pose = [0.2, 0.15, 0.1, 0, 0, 0, 1]
    log.outcomes = [
        {'id': 'a', 'container': 0, 'status': 'placed', 'reason': '', 'settled_pose': pose},
        {'id': 'b', 'container': 0, 'status': 'toppled', 'reason': 'x', 'settled_pose': pose},
        {'id': 'c', 'container': 0, 'status': 'rejected_invalid', 'reason': 'y',
         'settled_pose': pose},
        {'id': 'd', 'container': 0, 'status': 'arm_failed', 'reason': 'z', 'settled_pose': pose},
    ]
    log.placements = {'a': {'extents': [0.4, 0.3, 0.2], 'container': 0}}
    cfg = DemoConfig(out_dir=tmp_path, sequence_file=tmp_path / 's.json')
    rec = placements_record(log, cfg, {'utilization': 0.1})
    assert rec['placements'] == [{'id': 'a', 'container': 0, 'position': [0.0, 0.0, 0.0],
                                  'size': [0.4, 0.3, 0.2]}]
    assert [t['id'] for t in rec['toppled']] == ['b'] and rec['unplaced'] == ['c']
    assert rec['arm_failed'] == [{'id': 'd', 'reason': 'z'}]


@pytest.fixture()
def cell_node():
    """A cell node in this process (no spin): its services are called directly."""
    import os

    import rclpy

    os.environ['ROS_DOMAIN_ID'] = str(domain(1))
    rclpy.init()
    from bpp_sim.cell_node import CellNode

    node = CellNode()
    outcomes = []
    node.outcome_pub.publish = outcomes.append
    yield node, outcomes
    node.destroy_node()
    rclpy.try_shutdown()


def _spawn(node, box_id, size):
    from bpp_msgs.srv import SpawnBox

    req = SpawnBox.Request()
    req.box.id = box_id
    req.box.size.x, req.box.size.y, req.box.size.z = size
    return node._on_spawn(req, SpawnBox.Response())


def test_cell_accounts_for_invalid_and_rejected_boxes_and_reset_clears(cell_node):
    from bpp_msgs.msg import PlacementOutcome
    from bpp_msgs.srv import ResetCell

    node, outcomes = cell_node
    from bpp_msgs.srv import SpawnBox

    bad = _spawn(node, 'nan', (0.2, math.nan, 0.2))
    assert not bad.success and bad.status == SpawnBox.Response.REJECTED_INVALID
    assert _spawn(node, 'a', (0.3, 0.2, 0.2)).status == SpawnBox.Response.ACCEPTED
    assert _spawn(node, 'a', (0.3, 0.2, 0.2)).success          # a repeated request
    busy = _spawn(node, 'b', (0.3, 0.2, 0.2))
    assert not busy.success and 'busy' in busy.reason          # no outcome: the feed retries
    assert busy.status == SpawnBox.Response.BUSY
    # The agent finds no place for a: the cell takes it off the station and accounts for it.
    node._on_rejected(PlacementOutcome(box_id='a', status=PlacementOutcome.REJECTED_NO_FIT,
                                       reason='no fit'))
    assert [(o.box_id, o.status) for o in outcomes] == [
        ('nan', PlacementOutcome.REJECTED_INVALID), ('a', PlacementOutcome.REJECTED_NO_FIT)]
    rt = node.runtime
    assert rt.arrived == 2 and rt.station_box is None and 'a' not in rt.cell.parcels
    assert _spawn(node, 'b', (0.3, 0.2, 0.2)).success
    reply = node._on_reset(ResetCell.Request(seed=0), ResetCell.Response())
    assert reply.success and 'b' in reply.message              # cleared without an outcome
    assert rt.arrived == 0 and not any(rt.counts.values())
    assert not rt.cell.parcels and rt.station_box is None


def test_agent_reads_both_rep118_encodings_alike():
    """The lab swap: a RealSense sends 16UC1 millimetres, the simulated cell 32FC1 metres."""
    import os

    import rclpy

    from bpp_sim.physics.cell import Cell, CellConfig
    from bpp_sim.physics.parcels import ParcelSpec
    from bpp_sim.ros_conversions import camera_info_msg, depth_to_image_msg

    cell = Cell(CellConfig())
    cell.place_direct(ParcelSpec.from_size('x', (0.4, 0.3, 0.25)), 0,
                      np.array([0.3, 0.2, 0.125]), 0.0, np.random.default_rng(0))
    cell.settle()
    depth, _ = cell.render_depth(0)
    info = cell.camera_info(0)
    os.environ['ROS_DOMAIN_ID'] = str(domain(1))
    rclpy.init()
    try:
        from bpp_agent.agent_node import AgentNode

        node = AgentNode()
        node.info = [camera_info_msg(info['k'], info['width'], info['height'], p=info['p'])]
        maps = {}
        for encoding in ('32FC1', '16UC1'):
            node.observer.reset()   # each a first view: no memory of the other
            node.depth = [(0.0, depth_to_image_msg(depth, encoding=encoding))]
            node.observed_stamp = [None]
            node.observe()
            maps[encoding] = node.observer.observed_m[0].copy()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
        cell.close()
    assert np.abs(maps['32FC1'] - maps['16UC1']).max() < 0.002   # 1 mm quantisation
    box = maps['32FC1'][12:48, 7:33]                              # under the box, off its edges
    assert np.median(box) == pytest.approx(0.25, abs=0.01)
    assert np.median(maps['32FC1'][70:, 50:]) == pytest.approx(0.0, abs=0.01)


def _first_goal(params: dict, box: dict):
    """The ExecutePlacement goal an agent node with these parameters sends for one box into
    the empty container (as its camera sees it), no arm needed."""
    import os

    import rclpy

    from bpp_msgs.msg import BoxQueue
    from bpp_sim.ros_conversions import depth_to_image_msg

    os.environ['ROS_DOMAIN_ID'] = str(domain(1))
    args = ['--ros-args'] + [a for k, v in params.items()
                             for a in ('-p', f'{k}:={str(v).lower()}')]
    rclpy.init(args=args)
    try:
        from bpp_agent.agent_node import AgentNode

        node = AgentNode()
        node.depth = [(0.0, depth_to_image_msg(np.zeros((4, 4), np.float32)))]
        node.observe = lambda: node.observer.cells   # the empty container, as observed
        node._decide(BoxQueue(boxes=[box_msg(box)], at_pick_station=True))
        goal = node.pending_goal[0]
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return goal


@pytest.mark.parametrize('params, gap', [
    ({'corner_push': 0.01}, 0.004), ({'corner_push': 0.01, 'clear_release': False}, 0.0),
    ({'corner_push': 0.0}, 0.01), ({}, 0.01)])
def test_the_agent_leans_the_release_into_the_corner_it_plans_against(params, gap):
    """With a 1 cm lean a box planned in the empty container's -x / -y corner is sent toward
    both walls, as the direct-mode env releases it, and stops release_clearance (4 mm) short
    of them (flush without clear_release); with corner_push 0 (the default) it is sent to the
    centre of its cells, half the placement margin off each wall."""
    # The lean alone: without the arm's mask (a 0.1 m box in the far floor corner is below
    # what the arm reaches there, 0.15 m, and would go to the reject lane). DBL: the empty
    # container's (0, 0) corner.
    goal = _first_goal({'robot_packable': False, 'policy': 'dbl', **params},
                       {'id': 'a', 'mass': 1.0, 'size': [0.3, 0.2, 0.1]})
    q = goal.place_pose.pose.orientation
    turned = abs(q.z) > 0.5
    ext = (0.2, 0.3) if turned else (0.3, 0.2)
    pos = goal.place_pose.pose.position
    assert pos.x - ext[0] / 2 == pytest.approx(gap, abs=1e-6)
    assert pos.y - ext[1] / 2 == pytest.approx(gap, abs=1e-6)
    assert pos.z == pytest.approx(0.1 + 0.01)   # its top plus the release height


def test_the_agent_holds_a_narrow_parcel_off_its_centre_by_the_far_wall_and_says_so():
    """A 0.30 x 0.10 m parcel into the empty container: DBL's corner puts its centre 6 cm from
    the far wall, where the wrist meets the wall; the mask keeps it with the cup 2 cm toward
    the room, and the goal carries that grasp (the parcel's own frame) to the arm."""
    import math

    goal = _first_goal({'policy': 'dbl'}, {'id': 'n', 'mass': 1.0, 'size': [0.3, 0.1, 0.2]})
    q = goal.place_pose.pose.orientation
    yaw = 2.0 * math.atan2(q.z, q.w)
    g = goal.grasp_offset
    # Back in the container's frame: 2 cm toward the room (+y), none along the wall.
    gx = math.cos(yaw) * g.x - math.sin(yaw) * g.y
    gy = math.sin(yaw) * g.x + math.cos(yaw) * g.y
    assert goal.place_pose.pose.position.y == pytest.approx(0.06, abs=0.005)
    assert (gx, gy) == pytest.approx((0.0, 0.02), abs=1e-6)


def _limits():
    from bpp_arm.timing import MotionLimits
    return MotionLimits.for_robot()


def test_tracker_refuses_trajectories_over_the_ur10_limits():
    from bpp_arm.kinematics import JOINT_NAMES

    names = list(JOINT_NAMES)
    here = np.array([0.0, -1.0, 1.5, -2.1, -1.57, -1.7])
    tracker = TrajectoryTracker(names, _limits())
    fast = _trajectory(names, [0.1], [here + [1.0, 0, 0, 0, 0, 0]])
    assert 'over its limit' in tracker.load(joint_path(fast), 0.0, here)
    far = _trajectory(names, [5.0], [here + [0, 0, 4.0, 0, 0, 0]])
    assert 'outside the joint limits (elbow_joint)' in tracker.load(joint_path(far), 0.0, here)
    mixed = _trajectory(names, [1.0, 2.0], [here, here])
    mixed.points[0].velocities = [0.0] * 6
    assert 'velocities must be empty or given' in tracker.load(joint_path(mixed), 0.0, here)
    nan = _trajectory(names, [1.0], [here + [math.nan, 0, 0, 0, 0, 0]])
    assert 'finite' in tracker.load(joint_path(nan), 0.0, here)
    slow = _trajectory(names, [2.0], [here + [1.0, 0, 0, 0, 0, 0]])
    assert tracker.load(joint_path(slow), 0.0, here) == ''


def test_a_late_trajectory_starts_on_arrival_and_says_by_how_much():
    tracker = TrajectoryTracker(NAMES)
    msg = _trajectory(NAMES, [1.0], [[1.0, 1.0]])
    msg.header.stamp.sec = 10
    assert tracker.load(joint_path(msg), now=10.25, current=np.zeros(2)) == ''
    assert tracker.start == pytest.approx(10.25) and tracker.late == pytest.approx(0.25)
    msg.header.stamp.sec = 12   # ahead: starts then
    assert tracker.load(joint_path(msg), now=10.25, current=np.zeros(2)) == ''
    assert tracker.start == pytest.approx(12.0) and tracker.late == 0.0


def test_the_bag_recorder_keeps_going_when_the_disk_is_full(tmp_path, monkeypatch):
    import errno

    from rosbags.rosbag2 import Writer
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    from bpp_agent.recording import BagRecorder

    real = Writer.write
    calls = {'n': 0}

    def write(self, *args):
        calls['n'] += 1
        if calls['n'] > 3:
            raise OSError(errno.ENOSPC, 'No space left on device')
        return real(self, *args)

    monkeypatch.setattr(Writer, 'write', write)
    raw = serialize_message(Float64(data=1.0))
    with BagRecorder(tmp_path / 'bag') as bag:
        for i in range(10):
            bag.write('/x', 'std_msgs/msg/Float64', raw, i)
    assert bag.counts == {'/x': 3} and bag.lost == {'/x': 7}
    assert 'No space left' in bag.error


def test_agreement_allows_an_edge_one_cell_off_and_catches_a_missing_box():
    from bpp_agent.faults import agreement

    record = np.zeros((40, 30))
    record[5:20, 5:15] = 0.3
    observed = np.zeros_like(record)
    observed[4:20, 5:16] = 0.3      # one cell wider on two sides: the camera's view of edges
    assert agreement(observed, record) == 1.0
    assert agreement(np.zeros_like(record), record) < 0.95   # AGREE_SHARE is 0.98


def test_the_final_view_lag_says_when_the_last_image_predates_the_last_outcome():
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import Image

    from bpp_agent.graph import final_view_lag

    log = EpisodeLog()
    assert final_view_lag(log) is None                  # nothing seen, nothing to say
    log.outcomes = [{'id': 'a', 'sim_time': 7.0}, {'id': 'b', 'sim_time': 15.5}]
    log.last_depth[0] = Image()
    log.last_depth[0].header.stamp = Time(sec=12, nanosec=500_000_000)
    assert final_view_lag(log) == pytest.approx(3.0)    # the image before b's placement
    log.last_depth[0].header.stamp = Time(sec=18)
    assert final_view_lag(log) is None


@pytest.mark.parametrize('domain', [-1, 233, 250])
def test_a_domain_id_dds_cannot_use_is_a_clear_error_before_any_node_starts(tmp_path, domain):
    from bpp_agent.graph import GraphError, run_graph

    seq = tmp_path / 'seq.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': [{'id': 'a', 'size': [0.2, 0.2, 0.2]}]}))
    with pytest.raises(GraphError, match=f'ROS_DOMAIN_ID {domain} is out of range: use 0 to 232'):
        run_graph(DemoConfig(out_dir=tmp_path / 'run', sequence_file=seq, domain_id=domain))
    assert not (tmp_path / 'run' / 'logs' / 'cell_node.log').exists()


def test_a_sigterm_stops_the_graph_and_its_nodes(tmp_path):
    """A supervisor's SIGTERM ends run_graph as Ctrl-C does: every node process stopped, the
    record written, KeyboardInterrupt to the caller (a bench stops too)."""
    import os
    import signal
    import sys
    import threading
    import time

    from bpp_agent.graph import NODES, run_graph

    seq = tmp_path / 'seq.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': [{'id': 'a', 'size': [0.2, 0.2, 0.2]}]}))
    pids = tmp_path / 'pids'
    # Stand-ins for the nodes: they never publish, so the graph waits for them.
    stand_in = [sys.executable, '-c',
                f'import os, time; open({str(pids)!r}, "a").write(f"{{os.getpid()}}\\n"); '
                f'time.sleep(120)']
    cfg = DemoConfig(out_dir=tmp_path / 'run', sequence_file=seq,
                     domain_id=150 + os.getpid() % 50, commands={n: stand_in for n in NODES})
    before = signal.getsignal(signal.SIGTERM)
    timer = threading.Timer(3.0, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    started = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_graph(cfg, progress=lambda line: None)
    timer.cancel()
    assert time.monotonic() - started < 30
    assert signal.getsignal(signal.SIGTERM) == before
    started_pids = [int(v) for v in pids.read_text().split()]
    assert len(started_pids) >= 3
    for pid in started_pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert json.loads((tmp_path / 'run' / 'summary.json').read_text())['failure'] == \
        'interrupted'


def test_containers_record_counts_closed_and_open_containers_by_their_ids():
    from bpp_agent.graph import container_id_at, containers_record

    log = EpisodeLog()
    log.changes = [{'slot': 0, 'closed_id': 0, 'boxes': 30, 'utilization': 0.8, 'new_id': 2,
                    'sim_time': 100.0, 'ready_at': 110.0},
                   {'slot': 1, 'closed_id': 1, 'boxes': 20, 'utilization': 0.6, 'new_id': 3,
                    'sim_time': 200.0, 'ready_at': 210.0}]
    log.packing_state = {0: {'utilization': 0.3, 'boxes_placed': 9},
                         1: {'utilization': 0.0, 'boxes_placed': 0}}
    log.outcomes = [{'id': 'x', 'status': 'placed', 'container': 0, 'sim_time': 250.0}]
    # An outcome belongs to the container that stood in its slot then.
    assert [container_id_at(log, 0, t) for t in (50.0, 100.0, 150.0)] == [0, 0, 2]
    assert container_id_at(log, 1, 250.0) == 3
    rec = containers_record(log, 2)
    assert rec['containers_closed'] == 2 and rec['containers_used'] == 3
    assert rec['open_containers'] == [{'container': 2, 'slot': 0, 'boxes': 9,
                                       'utilization': 0.3}]
    assert rec['closed_utilization_mean'] == pytest.approx(0.7)
    assert rec['used_utilization_mean'] == pytest.approx(1.7 / 3)
    assert rec['closed_per_1000_parcels'] == pytest.approx(1000 * 2 / 50)


@pytest.mark.parametrize('args, words', [
    (['--containers', '3'], "out of the UR10's reach"),
    (['--containers', '0'], 'must be >= 1'),
    (['--cuts', '0'], '--cuts must be >= 1'),
    (['--containers', '2', '--change-fill', '1.5'], '--change-fill in [0, 1]')])
def test_demo_refuses_a_cell_it_cannot_build(tmp_path, capsys, args, words):
    """Before any node starts."""
    from bpp_agent.cli.main import main

    assert main(['demo', '--out', str(tmp_path / 'run'), *args]) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / 'run' / 'logs').exists()


def test_the_launch_file_and_the_agent_node_default_to_the_cells_learnt_policy():
    # The launch file imports `launch`, which the wheel install lacks: read its defaults.
    import ast
    from pathlib import Path
    from bpp_agent.policy import CELL_POLICY

    launch = Path(__file__).resolve().parents[1] / 'ros2_ws/src/bpp_sim/launch/cell.launch.py'
    args = next(node for node in ast.walk(ast.parse(launch.read_text()))
                if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'args')
    defaults = {k.value: v.elts[0].value for k, v in zip(args.value.keys, args.value.values)}
    assert defaults['policy'] == CELL_POLICY == 'ppo'
    node = (Path(__file__).resolve().parents[1]
            / 'ros2_ws/src/bpp_agent/bpp_agent/agent_node.py').read_text()
    assert "d('policy', CELL_POLICY," in node and "d('fallback_policy', CELL_FALLBACK," in node


@pytest.mark.parametrize('fallback', ['dbl', "''"])
def test_the_agent_on_a_container_no_checkpoint_fits_runs_its_fallback_or_says_why(fallback):
    import os

    import rclpy

    os.environ['ROS_DOMAIN_ID'] = str(domain(1))
    rclpy.init(args=['--ros-args', '-p', 'container_size:=[0.6, 0.4, 0.4]',
                     '-p', f'fallback_policy:={fallback}', '-p', 'robot_packable:=false'])
    try:
        from bpp_agent.agent_node import AgentNode
        from bpp_agent.policy import CheckpointError

        if fallback == 'dbl':
            node = AgentNode()   # the default policy (ppo) has no checkpoint for 60 x 40
            assert node.policy.name == 'dbl'
            node.destroy_node()
        else:
            with pytest.raises(CheckpointError, match='grid 60x40'):
                AgentNode()
    finally:
        rclpy.try_shutdown()
