"""The node graph end to end: conveyor, cell, arm and agent nodes as separate processes.

One short episode over loopback DDS in a domain of its own (the graph's supervisor sets it),
the agent on the cell's default policy (the shipped PPO for the 1.2 x 0.8 m container, as
`bpp demo` chooses it): every box is accounted for exactly once (an invalid one included), the
utilization matches the placed boxes, the placements file and the MCAP bag are valid, and the
bag shows the PPO's placements. A node that dies stops the rest
and the supervisor says which and why.
"""

from __future__ import annotations

import json
import math
import os
import sys

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('pybullet')

from bpp_agent.cli.demo import choose_policy  # noqa: E402
from bpp_agent.graph import DemoConfig, GraphError, run_graph  # noqa: E402
from bpp_agent.recording import bag_summary  # noqa: E402
from domains import domain  # noqa: E402

CONTAINER = (1.2, 0.8, 0.8)
BOXES = [
    {'id': 'a', 'size': [0.4, 0.3, 0.2], 'mass': 2.0},
    {'id': 'bad-size', 'size': [0.3, -0.2, 0.2]},
    {'id': 'b', 'size': [0.3, 0.3, 0.25], 'mass': 1.5},
    {'id': 'too-big', 'size': [1.5, 0.9, 0.3]},
    {'id': 'c', 'size': [0.35, 0.25, 0.2], 'mass': 1.0},
]


def _domain() -> int:
    return domain(2)


@pytest.fixture(scope='module')
def episode(tmp_path_factory):
    out = tmp_path_factory.mktemp('graph')
    seq = out / 'sequence.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': BOXES}))
    policy, checkpoint = choose_policy(None, '', (120, 80))
    cfg = DemoConfig(out_dir=out / 'run', sequence_file=seq, policy=policy,
                     checkpoint=checkpoint, domain_id=_domain(), timeout_s=240.0,
                     container_size=CONTAINER)
    summary = run_graph(cfg, progress=lambda line: print(line, flush=True))
    return out / 'run', summary


def test_every_box_is_accounted_for(episode):
    out, summary = episode
    outcomes = json.loads((out / 'outcomes.json').read_text())
    ids = [o['id'] for o in outcomes]
    assert sorted(ids) == sorted(b['id'] for b in BOXES), outcomes
    assert summary['all_accounted'] and summary['arrived'] == len(BOXES)
    status = {o['id']: o['status'] for o in outcomes}
    assert status['bad-size'] == 'rejected_invalid' and status['too-big'] == 'rejected_invalid'
    reasons = {o['id']: o['reason'] for o in outcomes}
    assert 'positive' in reasons['bad-size'] and 'larger' in reasons['too-big']
    counted = sum(summary[k] for k in ('placed', 'rejected', 'fallen', 'toppled', 'arm_failed'))
    assert counted == len(BOXES)
    # Three real boxes on an empty floor: the arm places them.
    assert summary['placed'] == 3, outcomes


def test_utilization_matches_the_placed_boxes(episode):
    out, summary = episode
    placements = json.loads((out / 'placements.json').read_text())
    volume = sum(p['size'][0] * p['size'][1] * p['size'][2] for p in placements['placements'])
    expected = volume / (CONTAINER[0] * CONTAINER[1] * CONTAINER[2])
    assert summary['utilization'] == pytest.approx(expected, rel=0.02)
    assert 0.05 < summary['utilization'] < 0.2
    for p in placements['placements']:
        assert all(-0.01 <= p['position'][i] and p['position'][i] + p['size'][i] <= c + 0.01
                   for i, c in enumerate(CONTAINER)), p


def test_summary_figures_are_measured(episode):
    _, summary = episode
    for key in ('cycle_time_s_mean', 'decision_ms_median', 'height_error_mm_mean',
                'realtime_factor', 'depth_rate_hz'):
        assert summary[key] is not None and summary[key] >= 0, key
    assert summary['height_error_mm_mean'] < 30.0
    assert summary['exit_codes'] and all(c in (0, None) for c in summary['exit_codes'].values())


def test_bag_is_valid_mcap_with_the_run_topics(episode):
    out, summary = episode
    assert list((out / 'bag').glob('*.mcap'))
    topics = bag_summary(out / 'bag')
    for topic in ('/joint_states', '/cell/placement_outcome', '/agent/placement',
                  '/conveyor/queue', '/cell/container_0/depth/image',
                  '/scaled_joint_trajectory_controller/joint_trajectory'):
        assert topics.get(topic, {}).get('count', 0) > 0, (topic, topics)
    assert topics['/cell/placement_outcome']['count'] == len(BOXES)
    assert topics['/cell/placement_outcome']['type'] == 'bpp_msgs/msg/PlacementOutcome'


def test_the_shipped_ppo_made_the_placements(episode):
    from rosbags.rosbag2 import Reader
    from bpp_agent.recording import make_typestore

    out, _ = episode
    store = make_typestore()
    with Reader(out / 'bag') as reader:
        conns = [c for c in reader.connections if c.topic == '/agent/placement']
        placements = [store.deserialize_cdr(raw, conn.msgtype)
                      for conn, _, raw in reader.messages(connections=conns)]
    assert len(placements) == 3
    assert all(p.policy == 'ppo' and math.isfinite(p.score) for p in placements)


def test_a_dead_node_stops_the_graph_with_the_reason(tmp_path):
    seq = tmp_path / 'sequence.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': BOXES[:1]}))
    dying = [sys.executable, '-c', 'import sys, time; time.sleep(1); sys.exit(3)']
    cfg = DemoConfig(out_dir=tmp_path / 'run', sequence_file=seq, policy='first-fit',
                     domain_id=_domain() + 1, timeout_s=60.0, record_bag=False,
                     container_size=CONTAINER, commands={'agent_node': dying})
    with pytest.raises(GraphError, match='agent_node exited with code 3'):
        run_graph(cfg, progress=lambda line: None)
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert 'agent_node' in summary['failure']
    # The others were stopped, not left running.
    assert all(code is not None for code in summary['exit_codes'].values())


def test_an_agent_restarted_mid_episode_resumes_from_the_observed_state(tmp_path):
    boxes = [b for b in BOXES if b['id'] in ('a', 'b', 'c')]
    seq = tmp_path / 'sequence.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': boxes}))
    from bpp_agent.graph import executable
    wrapper = [sys.executable, os.path.join(os.path.dirname(__file__),
                                            'agent_restart_wrapper.py'),
               executable('bpp_agent', 'agent_node')]
    cfg = DemoConfig(out_dir=tmp_path / 'run', sequence_file=seq, policy='first-fit',
                     domain_id=_domain() + 2, timeout_s=240.0, record_bag=False,
                     container_size=CONTAINER, commands={'agent_node': wrapper})
    summary = run_graph(cfg, progress=lambda line: print(line, flush=True))
    log = (tmp_path / 'run' / 'logs' / 'agent_node.log').read_text()
    assert 'restart: killed the agent after its first box' in log
    # The new agent decided the remaining boxes: every box placed once, nothing lost.
    assert summary['all_accounted'] is True
    assert (summary['arrived'], summary['placed']) == (3, 3)
    outcomes = json.loads((tmp_path / 'run' / 'outcomes.json').read_text())
    assert sorted(o['id'] for o in outcomes) == ['a', 'b', 'c']
