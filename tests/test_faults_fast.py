"""The fast subset of the fault matrix (`bpp faults --fast`): every scenario's invariant and
expectations hold. The whole matrix runs in `make faults` (docs/graph.md has its table)."""

from __future__ import annotations


import pytest

pytest.importorskip('rclpy')
pytest.importorskip('pybullet')

from bpp_agent.faults import run_matrix, SCENARIOS  # noqa: E402
from domains import domain  # noqa: E402

FAST = [name for name, s in SCENARIOS.items() if s.fast]


def test_the_fast_subset_is_small_and_named():
    assert 3 <= len(FAST) <= 4
    assert 'bad-boxes' in FAST and 'bad-sequence-file' in FAST


@pytest.mark.parametrize('name', FAST)
def test_fault_scenario_holds(name, tmp_path):
    row, = run_matrix([name], tmp_path, domain=domain(9 + FAST.index(name)),
                      progress=lambda line: print(line, flush=True))
    assert row['held'], row['problems']
