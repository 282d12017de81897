"""The arm node's executor: lockstep round trips per second and CPU, rclpy's
MultiThreadedExecutor against bpp_arm.ros_main.HandOffExecutor.

The simulated cell publishes a joint state and waits until the arm node acknowledges it (the
lockstep); this measures that exchange alone. An echo node in a child process (the executor
under test, 4 threads, a reentrant callback group as the arm node has) acknowledges every
state; this process sends the next state as soon as an acknowledgement comes. A measurement,
not a test (pytest does not collect bench_*.py):

    source env.sh && ROS_DOMAIN_ID=61 python3 tests/bench_executor.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import threading
import time

ROOT = Path(__file__).resolve().parents[1]


def echo(kind: str) -> None:
    import rclpy
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from bpp_arm.ros_main import HandOffExecutor

    rclpy.init()
    node = Node('bench_echo')
    ack = node.create_publisher(JointState, '/bench/ack', QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(
        JointState, '/bench/state', ack.publish,
        QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                   history=HistoryPolicy.KEEP_LAST),
        callback_group=ReentrantCallbackGroup())
    executor = {'stock': MultiThreadedExecutor, 'hand-off': HandOffExecutor}[kind](num_threads=4)
    executor.add_node(node)
    try:
        executor.spin()
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def measure(kind: str, seconds: float) -> dict:
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    child = subprocess.Popen([sys.executable, __file__, '--echo', kind])
    rclpy.init()
    node = Node('bench_lockstep')
    state = node.create_publisher(JointState, '/bench/state', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    acked = threading.Event()
    node.create_subscription(JointState, '/bench/ack', lambda _: acked.set(), QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE))
    spinner = threading.Thread(target=rclpy.spin, args=(node,), daemon=True)
    spinner.start()
    msg = JointState(name=[f'joint_{k}' for k in range(6)], position=[0.0] * 6)
    try:
        deadline = time.monotonic() + 30.0   # discovery
        while not acked.is_set():
            if time.monotonic() > deadline:
                raise RuntimeError('the echo node never answered')
            state.publish(msg)
            acked.wait(0.1)
        trips, resent, waits = 0, 0, []
        cpu0, begin = cpu_seconds(child.pid), time.monotonic()
        while time.monotonic() - begin < seconds:
            acked.clear()
            sent = time.monotonic()
            state.publish(msg)
            while not acked.wait(0.05):   # best effort: a lost state is sent again
                resent += 1
                state.publish(msg)
            waits.append(time.monotonic() - sent)
            trips += 1
        wall = time.monotonic() - begin
        cpu = cpu_seconds(child.pid) - cpu0
    finally:
        child.terminate()
        child.wait(10)
        node.destroy_node()
        rclpy.try_shutdown()
        spinner.join(5)
    waits.sort()
    return {'trips_per_s': trips / wall, 'echo_cpu_per_wall_s': cpu / wall,
            'median_ms': 1e3 * waits[len(waits) // 2], 'max_ms': 1e3 * waits[-1],
            'resent': resent}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--echo', choices=['stock', 'hand-off'], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo(args.echo)
        return 0
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'   # the network rule
    for kind in ('stock', 'hand-off'):
        r = measure(kind, args.seconds)
        print(f'{kind:>8}: {r["trips_per_s"]:7.1f} round trips/s, echo CPU '
              f'{100 * r["echo_cpu_per_wall_s"]:5.1f} % of a core, round trip median '
              f'{r["median_ms"]:.2f} ms, max {r["max_ms"]:.1f} ms, states sent again '
              f'{r["resent"]}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
