"""pack_sequence and make_env."""

import pytest

from bpp_agent.policy import make_policy
from bpp_agent.runner import make_env, pack_sequence
from bpp_sim.packing import datasets
from bpp_sim.packing.env import PackingConfig


def test_every_box_accounted_for_once():
    seq = datasets.rs125(2)
    rec = pack_sequence(seq, make_policy('dbl'), config=PackingConfig(stability='stack'))
    ids = [p['id'] for p in rec['placements']] + rec['unplaced']
    assert sorted(ids) == sorted(b.id for b in seq.boxes)
    assert rec['policy'] == 'dbl' and rec['decision_ms']['p95'] >= rec['decision_ms']['median']
    assert 0 < rec['utilization'] <= 1


def test_metric_cut_packs_in_metres():
    seq = datasets.metric_cut(0)
    rec = pack_sequence(seq, make_policy('dbl'),
                        config=PackingConfig(stability='com', candidates='extreme'))
    assert rec['unit'] == 'm' and rec['container']['size'] == [1.2, 0.8, 0.8]
    for p in rec['placements']:
        ends = zip(p['position'], p['size'], rec['container']['size'])
        assert all(v + s <= c + 1e-9 for v, s, c in ends)


def test_unknown_env():
    with pytest.raises(ValueError, match='unknown env'):
        make_env('gazebo', PackingConfig())
