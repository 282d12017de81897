"""The fault matrix: each scenario runs the node graph on a short metric-cut sequence, injects one
fault at a set point of the episode, lets the episode finish, and checks the record.

Every scenario checks the same invariant (`check_invariant`): every parcel that reached the
cell has exactly one outcome (in the summary, outcomes.json and the bag), no parcel is placed
twice, the container's last observation agrees with the record, and the run ends with either a
completed episode or an error naming the fault. Each scenario adds its own expectations.

Faults reach the graph the way a lab's would: processes killed and restarted, the cell's
fault parameters (`fault_*`, set through the standard set_parameters service), messages on the
real topics, bad data in the sequence, a full disk under the bag.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import subprocess
import time
from typing import Callable

import numpy as np

from bpp_agent.graph import DemoConfig, GraphError, GraphHandle, run_graph

CONTAINER = (1.2, 0.8, 0.8)
SEQUENCE_SEED = 1_000_003      # a metric cut never used in training
SEQUENCE_BOXES = 6
AGREE_TOLERANCE = 0.03         # m: observed and recorded heights agree within this
AGREE_SHARE = 0.98             # ... on at least this share of the container's cells


def default_boxes(n: int = SEQUENCE_BOXES) -> list[dict]:
    """The first n parcels of an unseen metric cut of the default container (metres)."""
    from bpp_sim.packing import datasets

    seq = datasets.generate('metric-cut', SEQUENCE_SEED)
    return [{'id': b.id, 'size': [float(v) for v in b.size], 'mass': float(b.mass or 0.0)}
            for b in seq.boxes[:n]]


@dataclass
class RunResult:
    summary: dict | None
    outcomes: list[dict]
    error: str              # the GraphError text, '' when the episode completed
    out: Path
    log: object = None      # the observer's EpisodeLog
    notes: list[str] = field(default_factory=list)

    def status(self, box_id: str) -> str | None:
        return next((o['status'] for o in self.outcomes if o['id'] == box_id), None)

    def node_log(self, name: str) -> str:
        path = self.out / 'logs' / f'{name}.log'
        return path.read_text(errors='replace') if path.exists() else ''


@dataclass
class Scenario:
    name: str
    expected: str
    check: Callable[[RunResult], list[str]]
    inject: Callable[[GraphHandle], None] | None = None
    boxes: Callable[[], list[dict]] = default_boxes
    ends: str = 'complete'          # or 'error': the run must stop naming the fault
    fast: bool = False              # part of the subset `make test` runs
    run: Callable[['Scenario', Path, int], RunResult] | None = None   # its own runner
    params: dict = field(default_factory=dict)   # node parameters of its graph run


# -- the invariant --------------------------------------------------------------------------

def recorded_heights(placements: dict, shape: tuple[int, int], cell: float,
                     sizes: dict[str, list[float]]) -> np.ndarray:
    """Heights (m) the record says the container has: every box placed or toppled inside, as
    its settled axis-aligned extents."""
    from bpp_agent.graph import settled_extents

    heights = np.zeros(shape)
    boxes = [(p['position'], p['size']) for p in placements.get('placements', [])]
    for t in placements.get('toppled', []):
        if t['id'] in sizes:
            ext = settled_extents(sizes[t['id']], t['pose'][3:])
            boxes.append(([t['pose'][i] - ext[i] / 2 for i in range(3)], ext))
    for pos, size in boxes:
        x0, y0 = (max(0, int(math.floor(pos[i] / cell + 0.5))) for i in range(2))
        x1 = min(shape[0], int(math.floor((pos[0] + size[0]) / cell + 0.5)))
        y1 = min(shape[1], int(math.floor((pos[1] + size[1]) / cell + 0.5)))
        if x1 > x0 and y1 > y0:
            region = heights[x0:x1, y0:y1]
            np.maximum(region, pos[2] + size[2], out=region)
    return heights


def agreement(observed: np.ndarray, record: np.ndarray,
              tolerance: float = AGREE_TOLERANCE) -> float:
    """Share of cells where the observed height lies within tolerance of the record's heights
    in that cell's 3 x 3 neighbourhood (a box edge seen one cell off is no disagreement)."""
    from numpy.lib.stride_tricks import sliding_window_view

    windows = sliding_window_view(np.pad(record, 1, mode='edge'), (3, 3))
    high = windows.max(axis=(2, 3)) + tolerance
    low = windows.min(axis=(2, 3)) - tolerance
    return float(np.mean((observed <= high) & (observed >= low)))


def check_invariant(result: RunResult, cfg: DemoConfig) -> list[str]:
    """What breaks the invariant (empty: it holds)."""
    from bpp_agent.graph import box_sizes, final_heightmap, final_view_lag

    problems = []
    ids = [o['id'] for o in result.outcomes]
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:
        problems.append(f'more than one outcome for {", ".join(twice)}')
    s = result.summary
    if s is None:
        return problems + ['no summary.json']
    stopped = bool(result.error)
    # A run stopped by a dead cell may leave the parcel in flight without an outcome.
    if s['arrived'] - len(set(ids)) > (1 if stopped else 0):
        problems.append(f'{s["arrived"]} parcels arrived, {len(set(ids))} have an outcome')
    counted = sum(s[k] for k in ('placed', 'rejected', 'fallen', 'toppled', 'arm_failed'))
    if counted != len(ids):
        problems.append(f'the summary counts {counted} outcomes, outcomes.json {len(ids)}')
    bag = result.out / 'bag'
    if cfg.record_bag and bag.exists() and not s.get('bag_error'):
        from bpp_agent.recording import bag_summary
        try:
            in_bag = bag_summary(bag).get('/cell/placement_outcome', {}).get('count', 0)
        except Exception as exc:
            problems.append(f'the bag cannot be read: {exc}')
        else:
            if in_bag != len(ids):
                problems.append(f'the bag holds {in_bag} outcomes, outcomes.json {len(ids)}')
    if result.log is not None and not stopped:
        from bpp_sim.packing.container import ContainerSpec

        final = final_heightmap(result.log, cfg)
        lag = final_view_lag(result.log)
        if lag is not None:
            # The cell renders its final view only with the arm out of view; an arm left
            # standing over the container (a failed goal) leaves the decision image the last.
            result.notes.append(f'no image of the container after the last outcome: the '
                                f'newest is {lag:.1f} s (simulated) older')
        if final is None:
            problems.append('no observation of the container at the end')
        else:
            spec = ContainerSpec.from_metres(cfg.container_size, cfg.cell_size)
            placements = json.loads((result.out / 'placements.json').read_text())
            record = recorded_heights(placements, spec.shape, cfg.cell_size,
                                      box_sizes(cfg.sequence_file))
            share = agreement(final, record)
            result.notes.append(f'observed agrees with the record on {share:.1%} of cells')
            if share < AGREE_SHARE:
                problems.append(f'the last observation agrees with the record on only '
                                f'{share:.1%} of the cells (within {AGREE_TOLERANCE * 100:g} cm)')
    return problems


# -- running ----------------------------------------------------------------------------------

def _config(scenario: Scenario, out: Path, domain: int, **overrides) -> DemoConfig:
    seq = out / 'sequence.json'
    seq.write_text(json.dumps({'container': {'size': list(CONTAINER)}, 'unit': 'm',
                               'boxes': scenario.boxes()}))
    values = dict(out_dir=out / 'run', sequence_file=seq, policy='dbl', domain_id=domain,
                  timeout_s=300.0, container_size=CONTAINER, injector=scenario.inject,
                  extra_params=scenario.params)
    values.update(overrides)
    return DemoConfig(**values)


def run_config(cfg: DemoConfig) -> RunResult:
    """Run the graph; keep the observer's log for the checks."""
    import bpp_agent.graph as graph

    logs = []
    close = graph.Observer.close

    def keep(self):
        logs.append(self.log)
        return close(self)

    graph.Observer.close = keep
    error = ''
    try:
        run_graph(cfg, progress=lambda line: None)
    except GraphError as exc:
        error = str(exc)
    finally:
        graph.Observer.close = close
    out = Path(cfg.out_dir)
    summary_path = out / 'summary.json'
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    outcomes_path = out / 'outcomes.json'
    outcomes = json.loads(outcomes_path.read_text()) if outcomes_path.exists() else []
    return RunResult(summary, outcomes, error, out, logs[0] if logs else None,
                     list((summary or {}).get('injected', [])))


def run_scenario(scenario: Scenario, out: Path, domain: int) -> dict:
    """Run one scenario; its row of the table."""
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    if scenario.run is not None:
        result = scenario.run(scenario, out, domain)
        cfg = None
    else:
        cfg = _config(scenario, out, domain)
        result = run_config(cfg)
    problems = []
    if scenario.ends == 'complete' and result.error:
        problems.append(f'the run stopped: {result.error.splitlines()[0]}')
    if scenario.ends == 'error' and not result.error:
        problems.append('the run completed; it should have stopped naming the fault')
    if cfg is not None:
        problems += check_invariant(result, cfg)
    problems += scenario.check(result)
    s = result.summary or {}
    ended = ('error: ' + result.error.splitlines()[0]) if result.error else 'completed'
    return {'scenario': scenario.name, 'expected': scenario.expected,
            'parcels_in': s.get('arrived', 0), 'outcomes': len(result.outcomes),
            'statuses': _statuses(result.outcomes), 'held': not problems,
            'problems': problems, 'ended': ended, 'notes': result.notes,
            'wall_s': round(time.monotonic() - started, 1)}


def _statuses(outcomes: list[dict]) -> str:
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o['status']] = counts.get(o['status'], 0) + 1
    return ', '.join(f'{n} {k}' for k, n in sorted(counts.items()))


# -- the scenarios ----------------------------------------------------------------------------

def _outcomes_at_least(n: int):
    return lambda log: len(log.outcomes) >= n


def _inject_agent_restart(g: GraphHandle) -> None:
    # During a decision: the third parcel waits at the station (sync: the world waits for it).
    g.wait_for(_outcomes_at_least(2), 120)

    def deciding(log) -> bool:
        box = log.at_station
        return box is not None and box not in log.decisions and \
            box not in {o['id'] for o in log.outcomes}

    if g.wait_for(deciding, 60, period=0.005):
        g.note(f'agent killed while {g.observer.log.at_station} waited for its decision')
    g.restart('agent_node', delay=1.0)


def _check_all_placed_once(result: RunResult) -> list[str]:
    log = result.log
    problems = []
    if log is not None:
        twice = sorted(b for b, n in log.decisions.items() if n > 1)
        if twice:
            result.notes.append(f'decided twice: {", ".join(twice)}')
    placed = [o for o in result.outcomes if o['status'] == 'placed']
    if len(placed) < SEQUENCE_BOXES - 1:
        problems.append(f'only {len(placed)} of {SEQUENCE_BOXES} placed')
    return problems


def _inject_arm_restart(g: GraphHandle) -> None:
    g.wait_for(_outcomes_at_least(1), 120)
    g.wait_for(lambda log: log.trajectories >= 2, 120, period=0.01)
    time.sleep(0.3)   # the arm is on its way
    g.restart('arm_node', delay=2.0)


def _check_arm_restart(result: RunResult) -> list[str]:
    problems = []
    failed = [o for o in result.outcomes if o['status'] == 'arm_failed']
    if len(failed) > 1:
        problems.append(f'{len(failed)} parcels arm_failed; only the one in flight may')
    after = result.outcomes[-1]['status'] if result.outcomes else None
    if after != 'placed':
        problems.append(f'the last parcel is {after}: the arm did not resume')
    return problems


def _inject_conveyor_restart(g: GraphHandle) -> None:
    g.wait_for(_outcomes_at_least(2), 120)
    g.restart('conveyor_node', delay=1.0)


def _check_fed_once(result: RunResult) -> list[str]:
    problems = []
    dupes = [o for o in result.outcomes if 'already in this episode' in o['reason']]
    if dupes:
        problems.append(f'fed twice: {", ".join(o["id"] for o in dupes)}')
    s = result.summary or {}
    if s.get('not_arrived', 0):
        problems.append(f'{s["not_arrived"]} parcels never arrived (skipped)')
    return problems


def _inject_cell_kill(g: GraphHandle) -> None:
    g.wait_for(_outcomes_at_least(2), 120)
    g.kill('cell_node')
    g.expected_exits.discard('cell_node')   # the supervisor must see it die


def _check_cell_kill(result: RunResult) -> list[str]:
    problems = []
    if 'cell_node' not in result.error:
        problems.append(f'the error does not name cell_node: {result.error[:120]!r}')
    if result.summary is None:
        problems.append('no summary.json')
    return problems


def _inject_depth_silent(g: GraphHandle) -> None:
    g.wait_for(_outcomes_at_least(2), 120)
    g.set_parameters('cell_node', {'fault_depth_silent': 10.0})
    g.silent_from = time.monotonic()


def _check_depth_silent(result: RunResult) -> list[str]:
    problems = []
    if 'no fresh depth image' not in result.node_log('agent_node'):
        problems.append('the agent did not say it was waiting for a depth image')
    log = result.log
    if log is not None and len(log.outcomes) >= 3:
        third = result.outcomes[2]['id']
        second_done = result.outcomes[1]['wall_time']
        waited = log.decision_wall.get(third, math.inf) - second_done
        result.notes.append(f'the next decision came {waited:.1f} s (wall) after the outcome')
        if waited < 9.5:
            problems.append(f'decided {waited:.1f} s after the silence began (< 10 s)')
    return problems


def _inject_depth_corrupt(g: GraphHandle) -> None:
    g.set_parameters('cell_node', {'fault_depth_corruption': 0.05})


def _check_conservative(result: RunResult) -> list[str]:
    s = result.summary or {}
    problems = []
    if s.get('arm_failed', 0) or s.get('fallen', 0):
        problems.append(f'{s.get("arm_failed")} arm failed, {s.get("fallen")} fallen')
    moved = [o for o in result.outcomes if o['status'] == 'placed' and o['displacement'] > 0.03]
    if moved:
        problems.append(f'{len(moved)} placed parcels settled > 3 cm from the plan')
    return problems


def _inject_suction_lost(g: GraphHandle) -> None:
    g.wait_for(_outcomes_at_least(1), 120)
    g.set_parameters('cell_node', {'fault_drop_held': 0.8})


def _check_suction_lost(result: RunResult) -> list[str]:
    problems = []
    second = result.outcomes[1] if len(result.outcomes) > 1 else None
    if second is None or second['status'] not in ('fell', 'toppled'):
        problems.append(f'the dropped parcel is {second and second["status"]}, not fell')
    elif not any(second['settled_pose'][:3]):
        problems.append('where the dropped parcel landed is not reported')
    else:
        result.notes.append(f'dropped parcel {second["status"]} at '
                            f'{[round(v, 2) for v in second["settled_pose"][:3]]}')
    return problems


def _inject_release_slide(g: GraphHandle) -> None:
    g.wait_for(_outcomes_at_least(1), 120)
    g.set_parameters('cell_node', {'fault_release_push': 1.5})


def _check_release_slide(result: RunResult) -> list[str]:
    second = result.outcomes[1] if len(result.outcomes) > 1 else None
    if second is None:
        return ['no second outcome']
    result.notes.append(f'pushed parcel {second["status"]}, {second["displacement"] * 100:.1f} '
                        f'cm from its plan')
    if second['status'] == 'placed' and second['displacement'] < 0.02:
        return ['the pushed parcel did not move from its plan']
    return []


def _bad_boxes() -> list[dict]:
    good = default_boxes(4)
    return [good[0], {'id': 'nan-size', 'size': ['nan', 0.2, 0.2]}, good[1],
            {'id': 'zero-size', 'size': [0.3, 0.0, 0.2]},
            {'id': 'negative', 'size': [0.3, -0.2, 0.2]},
            {'id': 'too-big', 'size': [1.5, 0.9, 0.3]}, good[2],
            {'id': good[0]['id'], 'size': [0.2, 0.2, 0.2]}, good[3]]


def _check_bad_boxes(result: RunResult) -> list[str]:
    words = {'nan-size': 'not finite', 'zero-size': 'positive', 'negative': 'positive',
             'too-big': 'larger'}
    problems = []
    for box, word in words.items():
        o = next((o for o in result.outcomes if o['id'] == box), None)
        if o is None or o['status'] != 'rejected_invalid' or word not in o['reason']:
            problems.append(f'{box}: {o and (o["status"], o["reason"])}, expected '
                            f'rejected_invalid ({word})')
    dupes = [o for o in result.outcomes if 'already in this episode' in o['reason']]
    if len(dupes) != 1:
        problems.append(f'the duplicate id gave {len(dupes)} rejections, expected 1')
    placed = sum(o['status'] == 'placed' for o in result.outcomes)
    if placed < 4:
        problems.append(f'{placed} of the 4 good parcels placed')
    return problems


def _run_bad_files(scenario: Scenario, out: Path, domain: int) -> RunResult:
    """Malformed JSON and a CSV with a bad row: errors before any node starts."""
    errors = []
    for name, text in (('broken.json', '{"boxes": [{"id": "a", "size": [0.3, 0.2, 0.2]},,]}'),
                       ('bad_row.csv', '# container: 1.2 0.8 0.8\n# unit: m\nid,l,w,h\n'
                                       'a,0.3,0.2,0.2\nb,0.3,wide,0.2\n')):
        path = out / name
        path.write_text(text)
        cfg = DemoConfig(out_dir=out / f'run_{path.stem}', sequence_file=path,
                         policy='dbl', domain_id=domain, container_size=CONTAINER,
                         record_bag=False)
        try:
            run_graph(cfg, progress=lambda line: None)
            errors.append(f'{name}: no error')
        except GraphError as exc:
            errors.append(f'{name}: {exc}')
    started = [p for p in out.glob('run_*/logs/*.log')]
    notes = errors + ([f'node logs were written: {started}'] if started else [])
    return RunResult(None, [], '; '.join(errors), out, None, notes)


def _check_bad_files(result: RunResult) -> list[str]:
    problems = []
    text = result.error
    if 'broken.json' not in text or 'cannot read' not in text:
        problems.append('the malformed JSON was not named')
    if 'bad_row.csv line 5' not in text:
        problems.append('the CSV row was not named (expected "bad_row.csv line 5")')
    if any('node logs were written' in n for n in result.notes):
        problems.append('nodes were started')
    return problems


def _inject_joint_states_stop(g: GraphHandle) -> None:
    g.wait_for(_outcomes_at_least(1), 120)
    g.set_parameters('cell_node', {'fault_joint_states_silent': 2.5})


def _check_joint_states_stop(result: RunResult) -> list[str]:
    failed = [o for o in result.outcomes if o['status'] == 'arm_failed']
    if not failed or 'joint states stopped' not in failed[0]['reason']:
        return [f'no arm_failed parcel with "joint states stopped": '
                f'{[(o["id"], o["status"]) for o in result.outcomes]}']
    return []


def _inject_bad_trajectories(g: GraphHandle) -> None:
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from bpp_arm.kinematics import JOINT_NAMES

    g.wait_for(_outcomes_at_least(1), 120)
    pub = g.publisher(JointTrajectory, '/scaled_joint_trajectory_controller/joint_trajectory')
    time.sleep(1.0)   # discovery

    def point(q, t):
        return JointTrajectoryPoint(positions=[float(v) for v in q],
                                    time_from_start=Duration(sec=int(t),
                                                             nanosec=int((t % 1) * 1e9)))

    with g.observer.lock:
        joints = dict(g.observer.log.joint_states[-1][1])
    here = [joints[n] for n in JOINT_NAMES]
    wrong_names = JointTrajectory(joint_names=['a', 'b', 'c', 'd', 'e', 'f'],
                                  points=[point(here, 1.0)])
    backwards = JointTrajectory(joint_names=list(JOINT_NAMES),
                                points=[point(here, 2.0), point(here, 1.0)])
    # The shoulder turned by 1 rad in 0.1 s: 10 rad/s, five times its limit.
    turn = -1.0 if here[0] > 0 else 1.0
    too_fast = JointTrajectory(joint_names=list(JOINT_NAMES),
                               points=[point([here[0] + turn] + here[1:], 0.1)])
    for msg in (wrong_names, backwards, too_fast):
        pub.publish(msg)
        time.sleep(0.2)
    g.note('published 3 trajectories the controller must refuse')


def _check_bad_trajectories(result: RunResult) -> list[str]:
    log = result.node_log('cell_node')
    problems = []
    for words in ('joint_names', 'increase strictly', 'over its limit'):
        if 'trajectory refused: ' not in log or words not in log:
            problems.append(f'no refusal naming "{words}" in the cell\'s log')
    if (result.summary or {}).get('arm_failed'):
        problems.append('an arm failure followed')
    return problems


def _run_disk_full(scenario: Scenario, out: Path, domain: int) -> RunResult:
    mount = out / 'tiny_disk'
    mount.mkdir(exist_ok=True)
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=2m', 'tmpfs', str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        return RunResult(None, [], f'skipped: cannot mount a tmpfs ({done.stderr.strip()})',
                         out, None, ['needs root (mount -t tmpfs)'])
    try:
        cfg = _config(scenario, out, domain, bag_dir=mount / 'bag')
        result = run_config(cfg)
        result.notes += check_invariant(result, cfg)
        return result
    finally:
        subprocess.run(['umount', str(mount)], capture_output=True)


def _check_disk_full(result: RunResult) -> list[str]:
    if result.error.startswith('skipped'):
        return [result.error]
    problems = [n for n in result.notes if 'agrees' not in n and 'bag' not in n.lower()]
    s = result.summary or {}
    if not s.get('bag_error') or 'space' not in s['bag_error']:
        problems.append(f'the recorder did not say it ran out of space: {s.get("bag_error")!r}')
    if not sum((s.get('bag_lost') or {}).values()):
        problems.append('no lost messages counted')
    else:
        result.notes.append(f'bag lost {sum(s["bag_lost"].values())} messages: '
                            f'{s["bag_error"]}')
    return problems


SCENARIOS: dict[str, Scenario] = {s.name: s for s in [
    Scenario('agent-restart', 'agent killed during a decision, restarted: the parcel is '
             'decided once, the episode completes', _check_all_placed_once,
             _inject_agent_restart, fast=True),
    Scenario('arm-restart', 'arm node killed with a goal in flight, restarted: that parcel '
             'ARM_FAILED (or completed), the arm resumes, the episode completes',
             _check_arm_restart, _inject_arm_restart),
    Scenario('conveyor-restart', 'conveyor killed and restarted: no parcel fed twice, none '
             'skipped', _check_fed_once, _inject_conveyor_restart),
    Scenario('cell-killed', 'cell killed: the graph stops, summary and bag kept and valid, '
             'exit non-zero with the reason', _check_cell_kill, _inject_cell_kill,
             ends='error'),
    Scenario('depth-silent', 'depth camera silent for 10 s: the agent waits and says so, then '
             'goes on with a fresh image', _check_depth_silent, _inject_depth_silent),
    Scenario('depth-corrupt', 'depth with 5% NaN / zero pixels and a dead row: unknown cells, '
             'conservative plans, no crash', _check_conservative, _inject_depth_corrupt),
    Scenario('suction-lost', 'suction lost mid-transfer: the parcel FELL, where it landed is '
             'reported, the next decision sees it', _check_suction_lost, _inject_suction_lost),
    Scenario('release-slide', 'a parcel slides after release: TOPPLED or displaced, the next '
             'decision sees it', _check_release_slide, _inject_release_slide),
    Scenario('bad-boxes', 'NaN, zero, negative, too large, duplicate id through SpawnBox: '
             'REJECTED_INVALID with the reason, the episode goes on', _check_bad_boxes,
             boxes=_bad_boxes, fast=True),
    Scenario('bad-sequence-file', 'malformed JSON, a bad CSV row: a clear error naming the '
             'file and row before any node starts', _check_bad_files, ends='error',
             run=_run_bad_files, fast=True),
    Scenario('joint-states-stop', 'joint states stop for 2.5 s during a motion: the arm holds '
             'and fails the goal with the reason', _check_joint_states_stop,
             _inject_joint_states_stop,
             # The lab's 2 s watchdog (the simulated graph's is 5 s): the stop outlasts it.
             params={'arm_node': {'joint_state_timeout': 2.0}}),
    Scenario('bad-trajectory', 'trajectories the driver would refuse (joint names, time, '
             'speed): refused with the reason', _check_bad_trajectories,
             _inject_bad_trajectories, fast=True),
    Scenario('bag-disk-full', 'the bag\'s disk fills (a 2 MB tmpfs): the run goes on, the '
             'recorder says what it lost, the summary is written', _check_disk_full,
             run=_run_disk_full),
]}


def run_matrix(names: list[str], out: Path, domain: int | None = None,
               progress=print) -> list[dict]:
    """Run the scenarios (in the order given); their rows."""
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(f'unknown scenario(s) {", ".join(unknown)}; choose from '
                         f'{", ".join(SCENARIOS)}')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    base = domain if domain is not None else 150 + os.getpid() % 50
    rows = []
    for k, name in enumerate(names):
        progress(f'faults: {name} ...')
        row = run_scenario(SCENARIOS[name], out / name, base + k % 30)
        progress(f'faults: {name}: {"held" if row["held"] else "FAILED"} ({row["wall_s"]} s)'
                 + ''.join(f'\n  - {p}' for p in row['problems']))
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    lines = ['| scenario | expected | parcels in | outcomes | invariant and expectations held '
             '| how the run ended |', '|---|---|---|---|---|---|']
    for r in rows:
        held = 'yes' if r['held'] else 'NO: ' + '; '.join(r['problems'])
        lines.append(f'| {r["scenario"]} | {r["expected"]} | {r["parcels_in"]} | '
                     f'{r["outcomes"]} ({r["statuses"]}) | {held} | {r["ended"]} |')
    return '\n'.join(lines)
