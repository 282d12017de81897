"""The conveyor node: feeds a sequence's parcels to the cell's pick station one at a time.

It reads a sequence file (or generates one from a dataset name and a seed), calls the cell's
spawn service for the next parcel once the previous one has an outcome, and publishes the
visible queue (the k next boxes, latched) whenever it changes. Box data is forwarded as it is:
the cell validates it and reports invalid boxes, so every box that arrives is accounted for in
one place. The end of the feed is an empty queue.

Topics (all remappable): publishes `/conveyor/queue` (bpp_msgs/BoxQueue, reliable, latched);
subscribes `/cell/placement_outcome`, `/cell/parcel_states`; calls `/cell/spawn_box`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
import time

from bpp_arm.ros_main import spin_node
from bpp_msgs.msg import Box, BoxQueue, PackingState, ParcelState, ParcelStates, PlacementOutcome
from bpp_msgs.srv import SpawnBox
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor)
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

# Latched so a node started (or restarted) mid-episode sees the current queue at once.
QUEUE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
EVENTS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def load_feed(path: str | None, dataset: str, seed: int,
              cell_size: float) -> list[dict]:
    """The boxes to feed, each {'id', 'size' (m, 3 floats), 'mass' (kg, 0 unknown)}.

    A JSON file is read without validation on purpose: bad box data must reach the cell, which
    rejects it with a reason and counts it. CSV goes through the strict sequence loader.
    Grid-unit sequences are converted to metres with cell_size.
    """
    from bpp_sim.packing import sequence as seqio

    if path:
        if Path(path).suffix.lower() == '.json':
            try:
                data = json.loads(Path(path).read_text(encoding='utf-8'))
            except (OSError, json.JSONDecodeError) as exc:
                raise seqio.SequenceError(f'{path}: cannot read a sequence ({exc})') from None
            if not isinstance(data, dict) or not isinstance(data.get('boxes'), list):
                raise seqio.SequenceError(f'{path}: missing "boxes": [...] list')
            unit, raw = data.get('unit', 'cells'), data['boxes']
        else:
            seq = seqio.load(path)
            unit, raw = seq.unit, seq.to_dict()['boxes']
    else:
        from bpp_sim.packing import datasets

        seq = datasets.generate(dataset, seed)
        unit, raw = seq.unit, seq.to_dict()['boxes']
    scale = 1.0 if unit == 'm' else cell_size
    feed = []
    for i, entry in enumerate(raw):
        entry = entry if isinstance(entry, dict) else {'size': entry}
        size = entry.get('size', [])
        size = list(size) if isinstance(size, (list, tuple)) else [size]
        feed.append({'id': str(entry.get('id', f'b{i}')),
                     'size': [_as_float(s) * scale for s in size],
                     'mass': _as_float(entry.get('mass') or 0.0)})
    return feed


def _as_float(value: object) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan  # the cell rejects it with the reason


def box_msg(entry: dict) -> Box:
    msg = Box(id=entry['id'], mass=float(entry['mass']))
    size = list(entry['size']) + [math.nan] * (3 - len(entry['size']))
    msg.size.x, msg.size.y, msg.size.z = (float(s) for s in size[:3])
    return msg


class ConveyorNode(Node):
    def __init__(self) -> None:
        super().__init__('conveyor_node')
        self.declare_parameter('sequence_file', '', ParameterDescriptor(
            description='JSON or CSV sequence to feed; empty: generate from dataset and seed'))
        self.declare_parameter('dataset', 'metric-cut', ParameterDescriptor(
            description='dataset generator used when sequence_file is empty'))
        self.declare_parameter('seed', 0, ParameterDescriptor(
            description='seed of the generated sequence',
            integer_range=[IntegerRange(from_value=0, to_value=2**31 - 1, step=1)]))
        self.declare_parameter('lookahead', 5, ParameterDescriptor(
            description='how many boxes the queue shows (the visible k)',
            integer_range=[IntegerRange(from_value=1, to_value=50, step=1)]))
        self.declare_parameter('cell_size', 0.01, ParameterDescriptor(
            description='metres per grid cell, for sequences in cells',
            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=1.0)]))
        self.declare_parameter('stop_on_no_fit', True, ParameterDescriptor(
            description='end the feed at the first box no container can take (the '
                        "literature's protocol); false: go on with the next box"))
        self.declare_parameter('max_consecutive_no_fit', 0, ParameterDescriptor(
            description='with stop_on_no_fit false: end the feed after this many boxes in a '
                        'row fit nowhere (0: never; the sequence runs to its end)',
            integer_range=[IntegerRange(from_value=0, to_value=100000, step=1)]))
        self.declare_parameter('retry_period', 1.0, ParameterDescriptor(
            description='seconds before a refused spawn (station busy) is tried again',
            floating_point_range=[FloatingPointRange(from_value=0.05, to_value=60.0)]))
        p = self.get_parameter
        self.lookahead = p('lookahead').value
        self.stop_on_no_fit = p('stop_on_no_fit').value
        self.max_no_fit = p('max_consecutive_no_fit').value
        self.no_fit_run = 0   # boxes in a row that fitted nowhere
        self.retry_period = p('retry_period').value
        self.feed = load_feed(p('sequence_file').value or None, p('dataset').value,
                              p('seed').value, p('cell_size').value)
        self.get_logger().info(f'{len(self.feed)} boxes to feed')

        self.queue_pub = self.create_publisher(BoxQueue, '/conveyor/queue', QUEUE_QOS)
        self.spawn_client = self.create_client(SpawnBox, '/cell/spawn_box')
        self.create_subscription(PlacementOutcome, '/cell/placement_outcome',
                                 self._on_outcome, EVENTS_QOS)
        self.create_subscription(ParcelStates, '/cell/parcel_states', self._on_parcels,
                                 rclpy.qos.qos_profile_sensor_data)
        # The cell's latched account: a conveyor (re)started mid-episode resumes after the
        # boxes that already have an outcome, so none is fed twice and none skipped.
        self.create_subscription(PackingState, '/cell/packing_state', self._on_packing_state,
                                 QoSProfile(depth=8, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.resumed = False
        self.started = time.monotonic()
        self.first_state_at: float | None = None
        self.declare_parameter('resume_wait', 3.0, ParameterDescriptor(
            description='wall seconds to wait for the cell\'s latched packing state before '
                        'the first spawn (a restarted conveyor resumes from it)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=60.0)]))
        self.resume_wait = self.get_parameter('resume_wait').value
        self.next_index = 0        # index of the box at (or on its way to) the pick station
        self.spawned = False       # the cell accepted feed[next_index]
        self.pending = None        # spawn future
        self.pending_since = 0.0
        self.retry_at = 0.0
        self.finished = False
        self.at_station = False
        self.station_pose = None
        # Retries and lost answers are watchdogs on the steady clock: in simulation the world
        # may wait for this node's spawn, and the simulated clock would wait with it.
        self.create_timer(0.05, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _now(self) -> float:
        return time.monotonic()

    def _on_packing_state(self, msg: PackingState) -> None:
        if self.resumed:
            return
        # The latched history holds older states too: the most outcomes seen is the account.
        done = sum((msg.placed, msg.rejected_no_fit, msg.rejected_invalid, msg.fell,
                    msg.toppled, msg.arm_failed))
        self.first_state_at = self.first_state_at or time.monotonic()
        if done > self.next_index:
            self.next_index = min(int(done), len(self.feed))

    def _resume(self) -> bool:
        """Wait for the cell's account before the first spawn (resume_wait at most, 0.3 s
        after its first message for the rest of the latched history)."""
        if self.resumed:
            return True
        now = time.monotonic()
        if self.first_state_at is None and now - self.started < self.resume_wait:
            return False
        if self.first_state_at is not None and now - self.first_state_at < 0.3:
            return False
        self.resumed = True
        if self.next_index:
            upcoming = self.feed[self.next_index]['id'] if self.next_index < len(self.feed) \
                else 'none'
            self.get_logger().info(f'resuming after {self.next_index} box(es) with an outcome: '
                                   f'next {upcoming}')
        return True

    def _tick(self) -> None:
        if not self._resume():
            return   # the cell's account first
        if self.pending is not None and self._now() - self.pending_since > self.retry_period * 5:
            # A service response can be lost while DDS is still matching the endpoints: ask
            # again (the cell answers a repeated request for the box it holds with success).
            self.get_logger().warning(f'no answer from /cell/spawn_box for '
                                      f'{self.feed[self.next_index]["id"]}; asking again')
            self.pending = None
        if self.finished or self.pending is not None or self.spawned:
            return
        if self.next_index >= len(self.feed):
            self._finish('the sequence ended')
            return
        if self._now() < self.retry_at or not self.spawn_client.service_is_ready():
            return
        req = SpawnBox.Request(box=box_msg(self.feed[self.next_index]))
        self.pending = self.spawn_client.call_async(req)
        self.pending_since = self._now()
        index = self.next_index
        self.pending.add_done_callback(lambda f: self._on_spawned(f, index))

    def _on_spawned(self, future, index: int) -> None:
        if future is self.pending:
            self.pending = None
        if index != self.next_index or self.spawned:
            return  # its outcome (a rejection) arrived before the response: already moved on
        box_id = self.feed[index]['id']
        resp = future.result()
        if resp is None:
            self.retry_at = self._now() + self.retry_period
            return
        if resp.success:
            self.spawned = True
            self.at_station = False
            self.publish_queue()
            return
        # Refused: an invalid box has its outcome from the cell (under its own name when its
        # id was already in the episode): the feed moves on. A busy station is retried.
        self.get_logger().warning(f'cell refused box {box_id}: {resp.reason}')
        if resp.status == SpawnBox.Response.REJECTED_INVALID:
            self.next_index += 1
            self.spawned = False
            self.no_fit_run = 0
            self._tick()
            return
        self.retry_at = self._now() + self.retry_period

    def _on_outcome(self, msg: PlacementOutcome) -> None:
        if self.next_index >= len(self.feed) or msg.box_id != self.feed[self.next_index]['id']:
            return
        self.next_index += 1
        self.spawned = False
        self.at_station = False
        no_fit = msg.status == PlacementOutcome.REJECTED_NO_FIT
        self.no_fit_run = self.no_fit_run + 1 if no_fit else 0
        if no_fit and self.stop_on_no_fit:
            self._finish(f'box {msg.box_id} fits nowhere ({msg.reason})')
        elif no_fit and self.max_no_fit and self.no_fit_run >= self.max_no_fit:
            self._finish(f'{self.no_fit_run} boxes in a row fit nowhere (the last '
                         f'{msg.box_id})')
        else:
            self._tick()   # the next box at once: in sync mode the world waits for it

    def _on_parcels(self, msg: ParcelStates) -> None:
        if not self.spawned or self.next_index >= len(self.feed):
            return
        entry = self.feed[self.next_index]
        for parcel in msg.parcels:
            if parcel.box_id != entry['id']:
                continue
            at_station = parcel.state == ParcelState.AT_PICK_STATION
            if at_station != self.at_station:
                self.at_station = at_station
                self.station_pose = (msg.header.frame_id, parcel.pose)
                self.publish_queue()

    def publish_queue(self) -> None:
        msg = BoxQueue()
        msg.header.stamp = self.get_clock().now().to_msg()
        if not self.finished:
            upcoming = self.feed[self.next_index:self.next_index + self.lookahead]
            msg.boxes = [box_msg(b) for b in upcoming]
            msg.at_pick_station = self.at_station
        if self.at_station and self.station_pose is not None and not self.finished:
            frame, pose = self.station_pose
            msg.pick_pose.header.frame_id = frame
            msg.pick_pose.header.stamp = msg.header.stamp
            msg.pick_pose.pose.position.x = pose.position.x
            msg.pick_pose.pose.position.y = pose.position.y
            # The top-face centre: the suction cup grips there (the parcel rests upright).
            msg.pick_pose.pose.position.z = pose.position.z + msg.boxes[0].size.z / 2
            msg.pick_pose.pose.orientation = pose.orientation
        self.queue_pub.publish(msg)

    def _finish(self, why: str) -> None:
        self.finished = True
        self.get_logger().info(f'feed finished after {self.next_index} of {len(self.feed)} '
                               f'boxes: {why}')
        self.publish_queue()


def main(args: list[str] | None = None) -> None:
    spin_node(ConveyorNode, args)


if __name__ == '__main__':
    main()
