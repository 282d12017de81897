"""HandOffExecutor: every callback handed to a worker once, long callbacks beside short ones."""

import os
import threading
import time

# A domain of our own, before rclpy creates any context; DDS discovery on loopback only.
os.environ['ROS_DOMAIN_ID'] = str(120 + (os.getpid() + 7) % 90)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import pytest  # noqa: E402

rclpy = pytest.importorskip('rclpy')

from rclpy.callback_groups import ReentrantCallbackGroup  # noqa: E402
from rclpy.node import Node  # noqa: E402

from bpp_arm.ros_main import HandOffExecutor  # noqa: E402


def test_each_callback_is_handed_over_once_and_a_long_one_runs_beside_the_rest():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node('hand_off_test', context=context)
    group = ReentrantCallbackGroup()
    ticks, long_ticks, long_calls = [], [], []
    node.create_timer(0.002, lambda: ticks.append(time.monotonic()), callback_group=group)

    def long_callback() -> None:
        long_calls.append(1)
        if not long_ticks:
            long_ticks.append(time.monotonic())
            time.sleep(0.5)   # blocks a worker, as an action goal does
            long_ticks.append(time.monotonic())

    node.create_timer(0.05, long_callback, callback_group=group)
    executor = HandOffExecutor(num_threads=3, context=context)
    executor.add_node(node)
    submitted = []
    submit = executor._executor.submit

    def counting_submit(fn, *args, **kwargs):
        submitted.append(fn)
        return submit(fn, *args, **kwargs)

    executor._executor.submit = counting_submit
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        time.sleep(1.5)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        spinner.join(5)
    assert len(long_ticks) == 2
    during = [t for t in ticks if long_ticks[0] < t < long_ticks[1]]
    assert len(during) > 20, 'the short timer stalled while the long callback ran'
    runs = len(ticks) + len(long_calls)
    # rclpy 7.1's executor submits a callback again until a worker starts it (many times per
    # run on a busy machine); handed over, each goes once, give or take a race per thousand.
    assert len(submitted) <= 1.05 * runs + 5, (len(submitted), len(ticks))
