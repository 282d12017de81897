"""The physics bench's structured-vs-physics comparison (bpp_sim.physics.bench.compare) with a
heuristic and with the shipped DQN it looks up by grid: both envs run every sequence, the row
names its planning, and every simulated box is counted. Short sequences; no rclpy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bpp_sim.packing import datasets
from bpp_sim.physics import bench


@pytest.fixture(scope='module')
def sequences() -> list:
    return [datasets.generate('rs125', np.random.default_rng(seed), n=8) for seed in (0, 1)]


@pytest.mark.parametrize('policy,packing', [
    ('dbl', {'candidates': 'extreme'}),
    ('dqn', {'candidates': 'corners', 'orientations': 'yaw', 'lookahead': 1}),
])
def test_compare_runs_both_envs_and_counts_every_box(sequences, policy, packing):
    row = bench.compare('rs125', 'stack', sequences, policy, packing=packing)
    assert row['policy'] == policy and row['candidates'] == packing['candidates']
    assert row['sequences'] == 2 and row['placement_margin'] == 0.0
    assert 0.0 < row['structured'] <= 1.0 and 0.0 < row['physics'] <= 1.0
    assert math.isclose(row['ratio'], row['physics'] / row['structured'])
    # At most 8 boxes per sequence enter the physics env; every one is classified.
    assert 0 < row['boxes'] <= 16
    assert 0 <= row['toppled_or_fallen'] + row['displaced'] <= row['boxes']
    ratios = [r['ratio'] for r in row['per_sequence']]
    assert row['below_target'] == sum(r < bench.PER_SEQUENCE_TARGET for r in ratios)
    assert row['same'] == sum(math.isclose(r['physics'], r['structured'], rel_tol=1e-9)
                              for r in row['per_sequence'])
