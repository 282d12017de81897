"""The one main() of every node: init, build the node, spin until Ctrl-C or shutdown, clean up.

The demo_nodes_py shape, written once: a node's console-script entry point is
`def main(args=None): spin_node(MyNode, args)`.
"""

from __future__ import annotations

import threading
from typing import Callable

import rclpy
from rclpy.executors import (ConditionReachedException, ExternalShutdownException,
                             MultiThreadedExecutor, ShutdownException, TimeoutException)
from rclpy.node import Node


HAND_OFF_TIMEOUT_S = 0.05


class HandOffExecutor(MultiThreadedExecutor):
    """rclpy's MultiThreadedExecutor, but the spinning thread waits until a worker thread has
    taken the callback it handed over.

    rclpy 7.1 (Jazzy) yields a submitted callback again and again until a worker starts it
    (ros2/rclpy#1452, fixed upstream in rclpy 10 by #1547): the spinning thread re-submits it
    in a loop that holds the GIL, so the workers barely start. An arm node fed joint states at
    a few hundred per wall second then sat at 100 % CPU and answered one state in seconds.
    Waiting on an event (which releases the GIL) until the worker has the callback removes
    the loop; a callback that runs long (an action goal) still runs beside the others."""

    def _spin_once_impl(self, timeout_sec=None, wait_condition=lambda: False) -> None:
        try:
            handler, _, _ = self.wait_for_ready_callbacks(timeout_sec, None, wait_condition)
        except (ExternalShutdownException, ShutdownException, TimeoutException,
                ConditionReachedException):
            return
        taken = threading.Event()

        def run() -> None:
            taken.set()
            handler()

        self._executor.submit(run)
        self._futures.append(handler)
        # Bounded: with every worker busy the callback waits in the pool's queue, as upstream.
        taken.wait(HAND_OFF_TIMEOUT_S)
        for future in self._futures[:]:
            if future.done():
                self._futures.remove(future)
                future.result()  # raise any exceptions


def spin_node(make_node: Callable[[], Node], args: list[str] | None = None,
              threads: int = 0) -> None:
    """Run one node in this process. threads > 0: a HandOffExecutor (multi-threaded) with
    that many threads (for a node whose callbacks block, e.g. an action server waiting on
    services); 0: rclpy's single-threaded spin."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        if threads > 0:
            executor = HandOffExecutor(num_threads=threads)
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
