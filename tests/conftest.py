"""Shared fixtures for the cross-package tests.

Network rule: every DDS participant these tests start stays on loopback, in a domain of its own.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# make test sets a per-run domain; a bare `pytest tests` still gets one of its own (10..109).
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 10))

sys.path.insert(0, str(Path(__file__).resolve().parent))
# Every test's domain is this run's plus an offset (domains.py), read before any test changes it.
import domains  # noqa: E402,F401


@pytest.fixture(scope='session')
def ros_env() -> dict[str, str]:
    """Environment for child processes that create nodes: loopback discovery, this run's domain."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env
