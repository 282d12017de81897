"""`bpp record`: record topics to a rosbag2 MCAP bag (ros2 bag record where it is missing)."""

from __future__ import annotations

import argparse
import signal
import time

HELP = 'record topics to a rosbag2 MCAP bag (ros2 bag record for the wheel environment)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('topics', nargs='*', metavar='TOPIC',
                        help='topics to record (default: every topic seen, see --all)')
    parser.add_argument('--all', action='store_true',
                        help='record every topic that appears while recording')
    parser.add_argument('--out', required=True, help='bag directory to create (must not exist)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many seconds (default: until SIGINT/SIGTERM)')


def _stop(*_) -> None:
    # SIGTERM (e.g. from bpp demo) ends the recording cleanly, like Ctrl-C.
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from bpp_agent.cli import CommandError
    from bpp_agent.recording import BagRecorder, bag_summary
    from bpp_agent.topic_tools import subscribe_raw

    if not args.topics and not args.all:
        raise CommandError('name the topics to record, or pass --all')
    wanted = {t if t.startswith('/') else '/' + t for t in args.topics}
    signal.signal(signal.SIGTERM, _stop)
    try:
        bag = BagRecorder(args.out)
    except FileExistsError as exc:
        raise CommandError(str(exc)) from None
    rclpy.init()
    node = Node('bpp_record')
    subscribed: dict[str, object] = {}
    start = time.monotonic()
    try:
        with bag:
            while rclpy.ok():
                for name, types in node.get_topic_names_and_types():
                    if name in subscribed or not types or (not args.all and name not in wanted):
                        continue
                    if '/_action/' in name or name in ('/rosout', '/parameter_events'):
                        continue
                    subscribed[name] = None
                    if types[0] not in bag.typestore.types:
                        node.get_logger().warning(f'not recording {name}: no definition of '
                                                  f'{types[0]} to store in the bag')
                        continue
                    try:
                        subscribed[name] = subscribe_raw(node, name, types[0], bag.write)
                    except ValueError as exc:
                        node.get_logger().warning(f'not recording {name}: {exc}')
                rclpy.spin_once(node, timeout_sec=0.1)
                if args.duration and time.monotonic() - start >= args.duration:
                    break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    missing = sorted(wanted - set(subscribed))
    for topic, info in sorted(bag_summary(args.out).items()):
        print(f'{topic}: {info["count"]} x {info["type"]}')
    if missing:
        print(f'never published: {", ".join(missing)}')
    return 0
