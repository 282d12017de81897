"""Every bpp_msgs type goes to another process over DDS and comes back intact."""

from __future__ import annotations

import base64
import subprocess
import sys
import time
from pathlib import Path

from msg_fill import fill
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is part of make setup; run make test')
from rclpy.action import ActionClient  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402

import bpp_msgs.action  # noqa: E402
import bpp_msgs.msg  # noqa: E402
import bpp_msgs.srv  # noqa: E402
from roundtrip_server import (FEEDBACK_SEED, MESSAGES, RESPONSE_SEED, RESULT_SEED,  # noqa: E402
                              SERVICES)

HERE = Path(__file__).resolve().parent
TIMEOUT_S = 30.0


def spin_until(node: Node, done, timeout: float = TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        rclpy.spin_once(node, timeout_sec=0.05)
    return True


@pytest.fixture(scope='module')
def server(ros_env):
    proc = subprocess.Popen([sys.executable, str(HERE / 'roundtrip_server.py')],
                            env=ros_env, cwd=HERE)
    yield proc
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope='module')
def node(server):
    rclpy.init()
    node = Node('roundtrip_client')
    ready = []
    sub = node.create_subscription(bpp_msgs.msg.Box, 'rt/ready', ready.append, 10)
    assert spin_until(node, lambda: ready or server.poll() is not None), \
        'the round-trip server never came up'
    assert server.poll() is None, f'the round-trip server exited with {server.returncode}'
    node.destroy_subscription(sub)
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


@pytest.mark.parametrize('name', MESSAGES)
def test_message_round_trip(node, name):
    cls = getattr(bpp_msgs.msg, name)
    seed = sum(map(ord, name))
    sent = fill(cls(), seed)
    got = []
    sub = node.create_subscription(cls, f'rt/out/{name}', got.append, 10)
    pub = node.create_publisher(cls, f'rt/in/{name}', 10)
    # Publish until the echo arrives: discovery of a new topic takes a moment.
    deadline = time.monotonic() + TIMEOUT_S
    while not got and time.monotonic() < deadline:
        pub.publish(sent)
        spin_until(node, lambda: bool(got), timeout=0.3)
    node.destroy_publisher(pub)
    node.destroy_subscription(sub)
    assert got, f'{name}: nothing came back within {TIMEOUT_S} s (seed {seed})'
    assert got[0] == sent


@pytest.mark.parametrize('name', SERVICES)
def test_service_round_trip(node, name):
    cls = getattr(bpp_msgs.srv, name)
    client = node.create_client(cls, f'rt/{name}')
    assert client.wait_for_service(timeout_sec=TIMEOUT_S), f'service rt/{name} not found'
    request = fill(cls.Request(), 3)
    future = client.call_async(request)
    assert spin_until(node, future.done), f'{name}: no response'
    response = future.result()
    field = 'reason' if hasattr(response, 'reason') else 'message'
    echoed = deserialize_message(base64.b64decode(getattr(response, field)), cls.Request)
    assert echoed == request
    expected = fill(cls.Response(), RESPONSE_SEED)
    expected.success = True
    setattr(expected, field, getattr(response, field))
    assert response == expected
    node.destroy_client(client)


def test_action_round_trip(node):
    action = bpp_msgs.action.ExecutePlacement
    client = ActionClient(node, action, 'rt/ExecutePlacement')
    assert client.wait_for_server(timeout_sec=TIMEOUT_S), 'action server not found'
    goal = fill(action.Goal(), 5)
    feedback = []
    send = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(f.feedback))
    assert spin_until(node, send.done), 'goal not answered'
    handle = send.result()
    assert handle.accepted
    result_future = handle.get_result_async()
    assert spin_until(node, result_future.done), 'no result'
    result = result_future.result().result
    assert deserialize_message(base64.b64decode(result.reason), action.Goal) == goal
    expected = fill(action.Result(), RESULT_SEED)
    expected.reason = result.reason
    assert result == expected
    assert feedback == [fill(action.Feedback(), FEEDBACK_SEED)]
    client.destroy()
