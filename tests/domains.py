"""The ROS domains the cross-package tests use.

Every one is derived from the run's ROS_DOMAIN_ID as it was when the tests started (make test
sets one per run, conftest gives a bare `pytest tests` one): `domain(offset)` is that base plus
a fixed offset per test, so a run stays inside ROS_DOMAIN_ID .. ROS_DOMAIN_ID + SPAN - 1 and
whoever sets the domain knows every domain the run can touch. The graph's supervisor and some
tests set os.environ['ROS_DOMAIN_ID'] themselves; the base is read once, before they do.
"""

from __future__ import annotations

import os

MAX_DOMAIN_ID = 232   # Fast DDS's ports overflow past it
SPAN = 13             # offsets 0 .. SPAN - 1 (the table below)
BASE = int(os.environ.get('ROS_DOMAIN_ID') or os.getpid() % 100 + 10)

# offset: who uses it
#  0       the run's own domain: child processes started with the ros_env fixture
#  1       test_graph_units (nodes in the test process)
#  2 - 4   test_graph_episode
#  5       test_graph_containers
#  6 - 8   test_graph_sim_time
#  9 - 12  test_faults_fast (one per fast scenario)


def domain(offset: int) -> int:
    """The run's base domain plus offset (0 .. SPAN - 1)."""
    if not 0 <= offset < SPAN:
        raise ValueError(f'domain offset {offset} is outside 0 .. {SPAN - 1}')
    d = BASE + offset
    if not 0 <= d <= MAX_DOMAIN_ID:
        raise ValueError(f'ROS_DOMAIN_ID {BASE} + {offset} is past {MAX_DOMAIN_ID}: start the '
                         f'tests with ROS_DOMAIN_ID at most {MAX_DOMAIN_ID - SPAN + 1}')
    return d
