"""The node graph on simulated time: the cell owns /clock, the others follow it.

In sync mode the world waits for every decision, goal and parcel, so the same episode run on
an idle machine and beside two CPU-bound processes (started and stopped by the test) must give
the same outcome for every parcel, the same placements and the same utilization. Every depth
image the cell published must have been taken with the arm out of the camera's view (checked
against the joint states, independently of the cell's own rule).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('pybullet')

from bpp_agent.graph import arm_in_view_at_images, DemoConfig, run_graph  # noqa: E402
from domains import domain as graph_domain  # noqa: E402

CONTAINER = (1.2, 0.8, 0.8)
BOXES = [
    {'id': 'a', 'size': [0.42, 0.31, 0.22], 'mass': 2.0},
    {'id': 'b', 'size': [0.28, 0.33, 0.25], 'mass': 1.5},
    {'id': 'c', 'size': [0.36, 0.24, 0.18], 'mass': 1.0},
    {'id': 'd', 'size': [0.5, 0.4, 0.3], 'mass': 3.0},
    {'id': 'e', 'size': [0.3, 0.2, 0.2], 'mass': 0.8},
]
BURN = 'import time\nend = time.monotonic() + 600\nwhile time.monotonic() < end:\n    pass\n'


def _run(tmp, name: str, domain: int, observer_log: list | None = None) -> dict:
    seq = tmp / 'sequence.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': BOXES}))
    cfg = DemoConfig(out_dir=tmp / name, sequence_file=seq, policy='dqn', domain_id=domain,
                     timeout_s=300.0, record_bag=False, container_size=CONTAINER,
                     time_scale='sync')
    summary = run_graph(cfg, progress=lambda line: print(f'[{name}] {line}', flush=True))
    outcomes = json.loads((tmp / name / 'outcomes.json').read_text())
    return {'summary': summary, 'outcomes': outcomes}


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('simtime')
    domain = graph_domain(6)
    idle = _run(tmp, 'idle', domain)
    # Two CPU-bound processes beside the graph on a 2-core machine (they end by themselves
    # after 10 minutes at the latest, and are stopped as soon as the run is done).
    burners = [subprocess.Popen([sys.executable, '-c', BURN]) for _ in range(2)]
    try:
        loaded = _run(tmp, 'loaded', domain + 1)
    finally:
        for p in burners:
            p.kill()
            p.wait(timeout=10)
    return idle, loaded


def _pose(o: dict) -> list[float]:
    return [round(v, 3) for v in o['settled_pose'][:3]]


def test_every_parcel_has_the_same_outcome_under_load(runs):
    idle, loaded = runs
    for run in (idle, loaded):
        assert run['summary']['all_accounted'], run['summary']
        assert run['summary']['arm_failed'] == 0, run['outcomes']
    a = {o['id']: (o['status'], o['container']) for o in idle['outcomes']}
    b = {o['id']: (o['status'], o['container']) for o in loaded['outcomes']}
    assert a == b
    assert sum(s == 'placed' for s, _ in a.values()) >= 4


def test_placements_and_utilization_are_identical_under_load(runs):
    idle, loaded = runs
    # Where the agent planned each box and where it settled (to the millimetre).
    plan = {o['id']: [round(v, 4) for v in o['planned_pose']] for o in idle['outcomes']}
    assert plan == {o['id']: [round(v, 4) for v in o['planned_pose']]
                    for o in loaded['outcomes']}
    assert {o['id']: _pose(o) for o in idle['outcomes']} == \
        {o['id']: _pose(o) for o in loaded['outcomes']}
    assert round(idle['summary']['utilization'], 3) == \
        round(loaded['summary']['utilization'], 3)
    # The load made it slower, in wall time only: the simulated cycle is the same.
    assert idle['summary']['cycle_time_s_mean'] == pytest.approx(
        loaded['summary']['cycle_time_s_mean'], abs=1e-6)


def test_the_summary_reports_the_time_mode_and_real_time_factors(runs):
    idle, _ = runs
    s = idle['summary']
    assert s['time_mode'] == 'sync'
    assert s['realtime_factor'] > 0 and s['realtime_factor_arm_moving'] > 0
    assert s['sequence_fill'] == pytest.approx(
        sum(b['size'][0] * b['size'][1] * b['size'][2] for b in BOXES)
        / (CONTAINER[0] * CONTAINER[1] * CONTAINER[2]), rel=1e-6)
    assert s['decision_images_with_arm'] == 0


def test_no_depth_image_shows_the_arm_over_the_container(tmp_path):
    """A run with periodic images too (2 simulated Hz, while the arm moves): none of them, and
    no decision image, was taken with the arm in the camera's view."""
    from bpp_agent.graph import Observer
    import bpp_agent.graph as graph

    seq = tmp_path / 'sequence.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': BOXES[:2]}))
    logs = []
    original = Observer.close

    def keep_log(self):
        logs.append(self.log)
        return original(self)

    cfg = DemoConfig(out_dir=tmp_path / 'run', sequence_file=seq, policy='first-fit',
                     domain_id=graph_domain(8), timeout_s=300.0, record_bag=False,
                     container_size=CONTAINER, time_scale='max', depth_rate=2.0)
    try:
        graph.Observer.close = keep_log
        summary = run_graph(cfg, progress=lambda line: None)
    finally:
        graph.Observer.close = original
    assert summary['placed'] == 2
    log = logs[0]
    assert len(set(log.depth_stamps)) >= 4, 'periodic images were published'
    checked, in_view = arm_in_view_at_images(log)
    assert len(checked) >= 3 and in_view == []
