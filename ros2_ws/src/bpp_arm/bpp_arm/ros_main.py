"""The one main() of every node: init, build the node, spin until Ctrl-C or shutdown, clean up.

The demo_nodes_py shape, written once: a node's console-script entry point is
`def main(args=None): spin_node(MyNode, args)`.
"""

from __future__ import annotations

from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node


def spin_node(make_node: Callable[[], Node], args: list[str] | None = None,
              threads: int = 0) -> None:
    """Run one node in this process. threads > 0: a MultiThreadedExecutor with that many
    threads (for a node whose callbacks block, e.g. an action server waiting on services);
    0: rclpy's single-threaded spin."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        if threads > 0:
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A stop signal that lands while the executor takes a message surfaces from the
        # bindings as a RuntimeError ("Unable to convert call argument"): once the context
        # is shut down (rclpy's signal handler does that first) it is the stop, not a fault.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
