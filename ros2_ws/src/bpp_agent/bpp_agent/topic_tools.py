"""What ros2cli's `topic echo` and `bag record` do, for the wheel environment that lacks ros2cli.

`bpp echo` and `bpp record` call these; on a full ROS install `ros2 topic echo` and
`ros2 bag record` work on the same topics.
"""

from __future__ import annotations

import importlib
import math
import time
from typing import Callable

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message


def message_class(type_name: str):
    """The Python class of 'pkg/msg/Type' (also 'pkg/Type')."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'not a message type name: {type_name!r} (expected pkg/msg/Type)')
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f'message type {type_name} is not available here ({exc})') from None


def message_to_dict(msg, max_array: int = 16):
    """A plain, printable structure of a message; long arrays are shortened with their length."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: message_to_dict(getattr(msg, name), max_array)
                for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (bytes, bytearray)) or (hasattr(msg, 'tolist') and hasattr(msg, 'dtype')):
        values = list(msg.tolist() if hasattr(msg, 'tolist') else msg)
        return _shorten(values, max_array)
    if isinstance(msg, (list, tuple)):
        return _shorten([message_to_dict(v, max_array) for v in msg], max_array)
    if isinstance(msg, float) and not math.isfinite(msg):
        return str(msg)
    return msg


def _shorten(values: list, max_array: int):
    if len(values) <= max_array:
        return values
    return values[:max_array] + [f'... ({len(values)} items)']


def format_message(msg, indent: int = 0, max_array: int = 16) -> str:
    """YAML-like text of a message, as `ros2 topic echo` prints it."""
    return _format(message_to_dict(msg, max_array), indent)


def _format(value, indent: int) -> str:
    pad = '  ' * indent
    if isinstance(value, dict):
        lines = []
        for key, item in value.items():
            if isinstance(item, dict) and item:
                lines.append(f'{pad}{key}:')
                lines.append(_format(item, indent + 1))
            elif isinstance(item, list) and item and isinstance(item[0], dict):
                lines.append(f'{pad}{key}:')
                for element in item:
                    # The element's first key goes on the dash line, the rest align under it.
                    lines.append(f'{pad}- ' + _format(element, indent + 1).lstrip())
            else:
                lines.append(f'{pad}{key}: {item!r}' if isinstance(item, str)
                             else f'{pad}{key}: {item}')
        return '\n'.join(lines)
    return f'{pad}{value}'


def subscription_qos(node: Node, topic: str, depth: int = 10) -> QoSProfile:
    """Best effort if any publisher of topic is best effort (it would not match reliable)."""
    qos = QoSProfile(depth=depth)
    for info in node.get_publishers_info_by_topic(topic):
        if info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT:
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
    return qos


def wait_for_topic_type(node: Node, topic: str, timeout_s: float) -> str | None:
    """The type name of topic once some publisher offers it, or None after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while True:
        for name, types in node.get_topic_names_and_types():
            if name == topic and types:
                return types[0]
        if time.monotonic() > deadline:
            return None
        rclpy.spin_once(node, timeout_sec=0.1)


def subscribe_raw(node: Node, topic: str, type_name: str,
                  callback: Callable[[str, str, bytes, int], None]):
    """Subscribe to topic delivering (topic, type, CDR bytes, receive time ns) to callback."""
    cls = message_class(type_name)
    qos = subscription_qos(node, topic)
    return node.create_subscription(
        cls, topic, lambda raw: callback(topic, type_name, raw, time.time_ns()), qos, raw=True)


def decode(raw: bytes, type_name: str):
    return deserialize_message(raw, message_class(type_name))
