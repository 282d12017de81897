"""`bpp echo TOPIC`: print the messages of any of our or common_interfaces' topics."""

from __future__ import annotations

import argparse

HELP = 'print the messages on a topic (ros2 topic echo for the wheel environment)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('topic', help='topic name, e.g. /bpp/placement')
    parser.add_argument('--type', dest='type_name', metavar='PKG/msg/TYPE',
                        help='message type (default: discovered from the publishers)')
    parser.add_argument('--count', type=int, default=0,
                        help='stop after this many messages (default: run until Ctrl-C)')
    parser.add_argument('--timeout', type=float, default=10.0,
                        help='seconds to wait for a publisher to appear (default 10)')
    parser.add_argument('--max-array', type=int, default=16,
                        help='print at most this many items of an array (default 16)')


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from bpp_agent.cli import CommandError
    from bpp_agent.topic_tools import decode, format_message, subscribe_raw, wait_for_topic_type

    topic = args.topic if args.topic.startswith('/') else '/' + args.topic
    rclpy.init()
    node = Node('bpp_echo')
    try:
        type_name = args.type_name or wait_for_topic_type(node, topic, args.timeout)
        if type_name is None:
            raise CommandError(f'no publisher on {topic} within {args.timeout:g} s '
                               '(pass --type to wait for one anyway)')
        seen = 0

        def show(_topic, type_name, raw, _t_ns):
            nonlocal seen
            seen += 1
            print(format_message(decode(raw, type_name), max_array=args.max_array))
            print('---', flush=True)

        try:
            subscribe_raw(node, topic, type_name, show)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        while rclpy.ok() and (args.count <= 0 or seen < args.count):
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
