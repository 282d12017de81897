"""The node graph with two containers: placements in both, a container change on the way, and
every parcel accounted for.

A short stream of parcels through the four nodes (sync mode): the agent's change rule closes a
container once its packed volume reaches 5 %, so the stream sees a change within a few parcels;
the dbl heuristic fills the oldest container first, so after the change the parcels go into
the other one.
"""

from __future__ import annotations

import json

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('pybullet')

from bpp_agent.graph import DemoConfig, run_graph  # noqa: E402
from domains import domain  # noqa: E402

CONTAINER = (1.2, 0.8, 0.8)
# 0.4 x 0.3 x 0.25 m: 3.9 % of a container each; two reach the 5 % change level.
BOXES = [{'id': f'b{i}', 'size': [0.4, 0.3, 0.25], 'mass': 1.0} for i in range(6)]


@pytest.fixture(scope='module')
def episode(tmp_path_factory):
    out = tmp_path_factory.mktemp('containers')
    seq = out / 'sequence.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': BOXES}))
    cfg = DemoConfig(out_dir=out / 'run', sequence_file=seq, policy='dbl',
                     domain_id=domain(5), timeout_s=600.0,
                     container_size=CONTAINER, record_bag=False, n_containers=2,
                     change_fill_level=0.05)
    summary = run_graph(cfg, progress=lambda line: print(line, flush=True))
    return out / 'run', summary


def test_every_parcel_is_accounted_for_across_a_container_change(episode):
    run, s = episode
    assert s['all_accounted'] and s['arrived'] == len(BOXES), s
    assert s['placed'] + s['toppled'] + s['fallen'] + s['arm_failed'] + s['rejected'] \
        == len(BOXES)
    assert s['containers_closed'] >= 1
    closed = s['closed_containers'][0]
    assert closed['container'] == 0 and closed['slot'] == 0 and closed['boxes'] >= 2
    assert closed['utilization'] == pytest.approx(closed['boxes'] * 0.4 * 0.3 * 0.25
                                                  / (1.2 * 0.8 * 0.8), abs=0.01)


def test_placements_span_both_containers_and_name_the_container_they_went_into(episode):
    run, s = episode
    outcomes = json.loads((run / 'outcomes.json').read_text())
    slots = {o['container'] for o in outcomes if o['status'] == 'placed'}
    assert slots == {0, 1}, outcomes
    record = json.loads((run / 'placements.json').read_text())
    # Container ids grow with each change: the closed one (0), the other (1), the new one (2).
    assert {p['container'] for p in record['placements']} <= {0, 1, 2}
    assert 0 in {p['container'] for p in record['placements']}
    assert s['containers_used'] == s['containers_closed'] + len(s['open_containers'])
