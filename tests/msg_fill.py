"""Fill any ROS 2 message with deterministic non-default values, from its type description.

Used to round-trip every bpp_msgs type: both ends build the same instance from the same seed,
so a field lost or mangled on the way shows up as inequality.
"""

from __future__ import annotations

import importlib
import random

from rosidl_parser.definition import (AbstractNestedType, AbstractString, Array, BasicType,
                                      NamespacedType)

INTEGER_RANGES = {
    'int8': (-128, 127), 'uint8': (0, 255), 'char': (0, 255), 'octet': (0, 255),
    'int16': (-2**15, 2**15 - 1), 'uint16': (0, 2**16 - 1),
    'int32': (-2**31, 2**31 - 1), 'uint32': (0, 2**32 - 1),
    'int64': (-2**63, 2**63 - 1), 'uint64': (0, 2**64 - 1),
}


def _message_class(t: NamespacedType):
    module = importlib.import_module('.'.join(t.namespaces))
    return getattr(module, t.name)


def _value(t, rng: random.Random):
    if isinstance(t, BasicType):
        name = t.typename
        if name == 'boolean':
            return True
        if name in ('float', 'double'):
            # Values exactly representable as float32 so 'float' fields compare equal.
            return rng.randint(1, 4000) / 8.0
        lo, hi = INTEGER_RANGES[name]
        return rng.randint(max(lo, 1), min(hi, 10_000))
    if isinstance(t, AbstractString):
        return 'v%06d' % rng.randint(0, 999_999)
    if isinstance(t, NamespacedType):
        return fill(_message_class(t)(), rng)
    if isinstance(t, Array):
        return [_value(t.value_type, rng) for _ in range(t.size)]
    if isinstance(t, AbstractNestedType):
        return [_value(t.value_type, rng) for _ in range(3)]
    raise TypeError(f'no filler for {t!r}')


def fill(msg, rng: random.Random | int = 0):
    """Set every field of msg (recursively) from rng; returns msg."""
    if not isinstance(rng, random.Random):
        rng = random.Random(rng)
    for name, slot_type in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES):
        value = _value(slot_type, rng)
        if isinstance(slot_type, Array) and isinstance(slot_type.value_type, BasicType):
            current = getattr(msg, name)
            current[:] = value
            continue
        setattr(msg, name, value)
    return msg
