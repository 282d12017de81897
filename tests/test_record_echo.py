"""bpp record writes a valid MCAP bag of our and common types; bpp echo prints a topic."""

from __future__ import annotations

import subprocess
import threading
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is part of make setup; run make test')
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402

import bpp_msgs.msg  # noqa: E402
import numpy as np  # noqa: E402
from bpp_sim.ros_conversions import depth_to_image_msg  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def publishers():
    """A node publishing a Box (reliable) and a depth Image (sensor QoS) at 20 Hz."""
    rclpy.init()
    node = Node('record_echo_publisher')
    box_pub = node.create_publisher(bpp_msgs.msg.Box, '/test/box', 10)
    img_pub = node.create_publisher(type(depth_to_image_msg(np.zeros((1, 1)))), '/test/depth',
                                    qos_profile_sensor_data)
    depth = np.full((24, 32), 1.5, dtype=np.float32)
    box = bpp_msgs.msg.Box(id='b7', mass=2.5)
    box.size.x, box.size.y, box.size.z = 0.3, 0.2, 0.1

    def tick():
        box_pub.publish(box)
        img_pub.publish(depth_to_image_msg(depth, frame_id='cam'))

    node.create_timer(0.05, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    thread.join(timeout=5)


def test_record_then_read_back(publishers, tmp_path, ros_env):
    bag = tmp_path / 'bag'
    out = subprocess.run([str(REPO / 'bpp'), 'record', '/test/box', '/test/depth', '/test/none',
                          '--out', str(bag), '--duration', '4'],
                         capture_output=True, text=True, timeout=120, env=ros_env)
    assert out.returncode == 0, out.stderr
    assert 'never published: /test/none' in out.stdout

    from bpp_agent.recording import bag_summary, make_typestore
    from rosbags.rosbag2 import Reader
    summary = bag_summary(bag)
    assert summary['/test/box']['type'] == 'bpp_msgs/msg/Box'
    assert summary['/test/depth']['type'] == 'sensor_msgs/msg/Image'
    assert summary['/test/box']['count'] > 5 and summary['/test/depth']['count'] > 5
    assert list(bag.glob('*.mcap')), 'no MCAP file in the bag'
    store = make_typestore()
    with Reader(bag) as reader:
        conn = next(c for c in reader.connections if c.topic == '/test/box')
        _, _, raw = next(reader.messages(connections=[conn]))
        msg = store.deserialize_cdr(raw, conn.msgtype)
    assert (msg.id, msg.mass, msg.size.x) == ('b7', 2.5, 0.3)


def test_echo_prints_fields(publishers, ros_env):
    out = subprocess.run([str(REPO / 'bpp'), 'echo', '/test/box', '--count', '2'],
                         capture_output=True, text=True, timeout=120, env=ros_env)
    assert out.returncode == 0, out.stderr
    assert "id: 'b7'" in out.stdout and 'mass: 2.5' in out.stdout
    assert out.stdout.count('---') == 2


def test_echo_without_publisher_is_a_clear_error(ros_env):
    out = subprocess.run([str(REPO / 'bpp'), 'echo', '/test/nobody', '--timeout', '1'],
                         capture_output=True, text=True, timeout=120, env=ros_env)
    assert out.returncode == 2
    assert 'no publisher on /test/nobody' in out.stderr
