"""`bpp bench graph`: the node graph on simulated time, whole containers, against the direct-mode
physics env.

For each metric-cut sequence (whole cuts of the 1.2 x 0.8 x 0.8 m container, known optimum 100%)
it runs the graph as `make demo` does (sync mode, the cell's default policy, reject lane; to the
end of the sequence, as the direct-mode env goes on past every box that fits nowhere), then in
`max` mode, and packs the same sequence with the same policy and planning in the direct-mode
physics env (placement-error seeds 0, 1, 2; boxes that fit nowhere skipped, as the reject lane
does). The first sequence is run once more in sync mode beside two CPU-bound processes (started
and stopped here): its outcome must be the idle run's, parcel for parcel.

`bench(seeds=..., physics_seeds=..., modes=...)` (`bpp bench graph --seeds / --sequences N /
--physics-seeds / --modes`) chooses the sequences, the placement-error seeds and which graph
runs to make: `sync`, `max`, `load` (the sync rerun beside the CPU-bound processes).
`--sequences N` takes N seeds from UNSEEN_SEED0.

The direct-mode env has no arm to plan: the graph runs here with the links as ghosts and
without the robot-packable mask (`TWIN_PARAMS`, unless `--param` sets them), so both choose
among the same placements and the bench measures the graph's fidelity, not robot-packability.

Printed: wall time, real-time factor (in all and while the arm moves), placed / reject lane /
toppled / fell / arm failed, utilization; direct-mode utilization min / median / max and the
graph's difference; then per mode, over the sequences, that difference's min / median / max and
how many sequences are within 2 points of the direct median and inside the direct env's own
min..max.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
from typing import Sequence

import numpy as np

from bpp_agent.policy import make_policy
from bpp_sim.robot_packable import RELEASE_CLEARANCE, RELEASE_HEIGHT

# The graph's settings that make it the direct env's twin (it has no arm planning).
TWIN_PARAMS: dict[str, dict] = {'agent_node': {'robot_packable': False},
                                'cell_node': {'arm_collisions': False}}
# Sequence seeds: the demo's, then two of the evaluation range (never used in training).
SEEDS = (7, 1_000_001, 1_000_002)
PHYSICS_SEEDS = (0, 1, 2)
# `--sequences N` starts here: metric cuts of the evaluation range (training uses seeds 0-4999)
# past the ones this bench, the physics bench's fidelity section (1,000,000-1,000,019) and the
# fault matrix (1,000,003) run: sequences no setting was tuned on.
UNSEEN_SEED0 = 1_000_101
# Graph runs: sync (the demo's mode), max, and load: the first sequence's sync run again beside
# two CPU-bound processes (its outcome must not change).
MODES = ('sync', 'max', 'load')
# The simulated-time target: the graph's utilization within 2 points of the direct env's.
TARGET_POINTS = 0.02
SUMMARY_KEYS = ('placed', 'reject_lane', 'arm_failed', 'fallen', 'toppled', 'all_accounted',
                'utilization', 'wall_time_s', 'realtime_factor', 'realtime_factor_arm_moving',
                'cycle_time_s_mean', 'cycle_wall_s_mean', 'decision_ms_median',
                'height_error_mm_mean')
BURN = 'import time\nend = time.monotonic() + 1800\nwhile time.monotonic() < end:\n    pass\n'


def parse_seeds(text: str) -> tuple[int, ...]:
    """'1000101,1000102' or '1000101-1000110' (inclusive), or a mix -> the seeds in order;
    ValueError naming the bad part (a negative, a repeat, an empty or reversed range)."""
    seeds: list[int] = []
    for part in text.split(','):
        part = part.strip()
        lo, dash, hi = part.partition('-')
        try:
            first = int(lo)
            last = int(hi) if dash else first
        except ValueError:
            raise ValueError(f'{part!r} is not a seed or a range A-B of seeds') from None
        if last < first:
            raise ValueError(f'range {part!r} is empty: write the lower seed first')
        seeds.extend(range(first, last + 1))
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        # Results are keyed by seed: a repeat would overwrite its first run.
        raise ValueError(f'seed(s) given twice: {", ".join(map(str, repeated))}')
    return tuple(seeds)


def parse_modes(text: str) -> tuple[str, ...]:
    """'sync,max,load' or any subset -> the modes in MODES' order; ValueError otherwise."""
    asked = {m.strip() for m in text.split(',') if m.strip()}
    unknown = sorted(asked - set(MODES))
    if unknown or not asked:
        raise ValueError(f'unknown mode(s) {", ".join(unknown) or "(none given)"}; '
                         f'choose from {", ".join(MODES)}')
    if 'load' in asked and 'sync' not in asked:
        # The loaded run is judged against the idle sync run of the same sequence.
        raise ValueError('mode load compares with the sync run: add sync')
    return tuple(m for m in MODES if m in asked)


def spread_summary(graph: Sequence[float], direct: Sequence[Sequence[float]],
                   points: float = TARGET_POINTS) -> dict:
    """Over sequences: graph utilization - direct-mode median, its min / median / max, how many
    are within `points` of that median, and how many inside the direct env's own min..max over
    its placement-error seeds (the spread from placement noise alone)."""
    diffs = [g - float(np.median(d)) for g, d in zip(graph, direct, strict=True)]
    # A tolerance for the float sums: a difference printed as 0.020 counts as within 2 points.
    eps = 1e-9
    within = sum(abs(x) <= points + eps for x in diffs)
    inside = sum(min(d) - eps <= g <= max(d) + eps for g, d in zip(graph, direct))
    stats = ({'min': min(diffs), 'median': float(np.median(diffs)), 'max': max(diffs)}
             if diffs else {'min': None, 'median': None, 'max': None})
    return {'sequences': len(diffs), **stats, 'points': points, 'within_points': within,
            'inside_direct_range': inside}


def summary_line(mode: str, s: dict, failed: int = 0) -> str:
    if not s['sequences']:
        return f'{mode}: no graph run completed ({failed} failed)'
    n = s['sequences']
    failures = f'; {failed} graph run(s) failed, left out' if failed else ''
    return (f'{mode}: graph - direct median over {n} sequence(s): min {s["min"]:+.3f} / '
            f'median {s["median"]:+.3f} / max {s["max"]:+.3f}; within '
            f'{s["points"] * 100:g} points: {s["within_points"]} of {n}; inside the direct '
            f'env\'s own min..max: {s["inside_direct_range"]} of {n}{failures}')


def _sequence(seed: int, out: Path, boxes: int | None = None) -> Path:
    from bpp_sim.packing import datasets, sequence as seqio

    seq = datasets.generate('metric-cut', seed)
    if boxes is not None:
        seq = seqio.Sequence(seq.container, seq.boxes[:boxes], seq.unit, seq.meta)
    path = out / f'metric_cut_{seed}.json'
    seqio.save(seq, path)
    return path


def twin_params(params: dict[str, dict] | None) -> dict[str, dict]:
    """TWIN_PARAMS under the given node parameters (those win)."""
    params = params or {}
    return {node: {**TWIN_PARAMS.get(node, {}), **params.get(node, {})}
            for node in sorted(set(TWIN_PARAMS) | set(params))}


def parse_node_params(items: Sequence[str]) -> dict[str, dict]:
    """['agent_node.corner_push=0.01', ...] -> {'agent_node': {'corner_push': 0.01}} (values
    read as YAML, as a params file would); ValueError naming the bad item."""
    import yaml

    from bpp_agent.graph import NODES

    params: dict[str, dict] = {}
    for item in items:
        key, eq, value = item.partition('=')
        node, dot, name = key.partition('.')
        if not eq or not dot or not name:
            raise ValueError(f'{item!r} is not NODE.PARAMETER=VALUE')
        if node not in NODES:
            raise ValueError(f'{item!r}: no node {node!r}; the nodes are {", ".join(NODES)}')
        params.setdefault(node, {})[name] = yaml.safe_load(value)
    return params


def direct_from_file(path: Path, seeds: Sequence[int], physics_seeds: Sequence[int]
                     ) -> dict[int, list[float]]:
    """The direct-mode figures of an earlier bench's JSON (--json), for the same sequences and
    placement-error seeds; ValueError saying what does not match."""
    data = json.loads(Path(path).read_text())
    data = data.get('graph', data)
    out = {}
    for seed in seeds:
        entry = data.get(str(seed))
        if entry is None or 'direct_physics' not in entry:
            raise ValueError(f'{path} has no direct-mode figures for sequence {seed}')
        if entry.get('physics_seeds', list(physics_seeds)) != list(physics_seeds) or \
                len(entry['direct_physics']) != len(physics_seeds):
            raise ValueError(f'{path}: sequence {seed} was packed with placement-error seeds '
                             f'{entry.get("physics_seeds", len(entry["direct_physics"]))}, '
                             f'not {list(physics_seeds)}')
        out[seed] = [float(v) for v in entry['direct_physics']]
    return out


def chosen_policy(path: Path, policy: str | None) -> tuple[str, str]:
    """(policy, checkpoint) the graph and its twin run on this sequence file: `policy`, or
    the demo's default, with the checkpoint for the sequence's container (bpp demo's choice)."""
    from bpp_agent.cli.demo import choose_policy
    from bpp_sim.packing.container import ContainerSpec
    from bpp_sim.packing import sequence as seqio

    container = tuple(float(c) for c in seqio.load(path).container)
    return choose_policy(policy, '', ContainerSpec.from_metres(container, 0.01).shape)


def _graph(path: Path, out: Path, mode: str, chosen: tuple[str, str], load: bool = False,
           domain_id: int | None = None, params: dict[str, dict] | None = None) -> dict:
    from bpp_agent.graph import DemoConfig, run_graph
    from bpp_sim.packing import sequence as seqio

    container = tuple(float(c) for c in seqio.load(path).container)
    policy, checkpoint = chosen
    # The whole sequence, as the direct-mode env packs it (every box that fits nowhere skipped),
    # not the demo's end after ten no-fits in a row: the same protocol on both sides.
    cfg = DemoConfig(out_dir=out, sequence_file=path, policy=policy, checkpoint=checkpoint,
                     time_scale=mode, record_bag=False, container_size=container,
                     timeout_s=1800.0, max_consecutive_no_fit=0, domain_id=domain_id,
                     extra_params=params or {})
    burners = [subprocess.Popen([sys.executable, '-c', BURN]) for _ in range(2 if load else 0)]
    try:
        summary = run_graph(cfg, progress=lambda line: None)
    finally:
        for p in burners:
            p.kill()
            p.wait(timeout=10)
    summary['outcomes'] = json.loads((out / 'outcomes.json').read_text())
    return summary


# How the direct-mode env releases each box: 'env', its own model (a 5 mm / 1 degree pick
# chain, leaned 1 cm toward what it is planned against, slid off what it overlaps); 'arm', as
# the simulated arm sets it down (where planned: the graph's placed boxes settle a median
# 0.3 mm from their plan; the agent's release height above its rest, its corner_push lean and
# its cleared release; slid off what it overlaps); 'arm-jitter', the same with 0.5 mm of
# placement error, so its placement-error seeds show how far millimetres alone move a
# sequence's result.
DIRECT_RELEASES = ('env', 'arm', 'arm-jitter')
ARM_JITTER = 0.0005   # m, per horizontal axis


def direct_physics(release: str, params: dict[str, dict] | None = None) -> dict:
    """config.extra['physics'] of the direct-mode twin for a DIRECT_RELEASES name."""
    if release not in DIRECT_RELEASES:
        raise ValueError(f'unknown direct release {release!r}; choose from '
                         f'{", ".join(DIRECT_RELEASES)}')
    if release == 'env':
        return {}
    agent = (params or {}).get('agent_node', {})
    sigma = ARM_JITTER if release == 'arm-jitter' else 0.0
    return {'placement_error': {'position_sigma': sigma, 'yaw_sigma': 0.0,
                                'release_height': float(agent.get('release_height',
                                                                  RELEASE_HEIGHT))},
            'corner_push': float(agent.get('corner_push', 0.0)),
            'slide_any_side': bool(agent.get('slide_any_side', True)),
            # The agent node's cleared release (its defaults: clear_release, RELEASE_CLEARANCE).
            'release_clearance': float(agent.get('release_clearance', RELEASE_CLEARANCE))
            if bool(agent.get('clear_release', True)) else None}


def _direct(path: Path, seed: int, chosen: tuple[str, str], physics: dict | None = None,
            params: dict[str, dict] | None = None) -> tuple[float, int]:
    """(utilization, parcels toppled or fallen) of the direct-mode twin on one sequence, with
    the graph's (policy, checkpoint); it plans with the agent node's support_margin when
    params set one (m; the env's in cells)."""
    from bpp_agent.graph import AGENT_SETTING
    from bpp_agent.runner import pack_sequence
    from bpp_sim.packing.env import PackingConfig
    from bpp_sim.packing.sequence import load

    seq = load(path)
    config = PackingConfig(stability=AGENT_SETTING['rule'],
                           orientations=AGENT_SETTING['orientations'],
                           candidates=AGENT_SETTING['candidates'], placement_margin=0.02,
                           on_unplaceable='skip', resolution=0.01,
                           support_margin=float((params or {}).get('agent_node', {}).get(
                               'support_margin', 0.0)) / 0.01,
                           extra={'physics': dict(physics or {})})
    name, checkpoint = chosen
    policy = make_policy(name, **({'checkpoint': checkpoint} if checkpoint else {}))
    record = pack_sequence(seq, policy, 'physics', config, seed=seed)
    return float(record['utilization']), len(record['toppled']) + len(record['fallen'])


def _same(a: list[dict], b: list[dict]) -> bool:
    def key(outcomes):
        return {o['id']: (o['status'], [round(v, 4) for v in o['planned_pose']],
                          [round(v, 3) for v in o['settled_pose'][:3]]) for o in outcomes}
    return key(a) == key(b)


def _progress(line: str) -> None:
    # Stderr, as each run ends: a long bench can be followed while the table waits for the end.
    print(f'bench graph: {line}', file=sys.stderr, flush=True)


def bench(quick: bool = False, seeds: Sequence[int] | None = None,
          physics_seeds: Sequence[int] | None = None, modes: Sequence[str] = MODES,
          domain_id: int | None = None, out_dir: Path | None = None,
          params: dict[str, dict] | None = None, direct_from: Path | None = None,
          direct_release: str = 'env', policy: str | None = None) -> dict:
    """Run the graph and the direct-mode env on each sequence; print the table and the summary.

    seeds / physics_seeds default to SEEDS / PHYSICS_SEEDS (their first under `quick`);
    modes is a subset of MODES; domain_id the graph's ROS_DOMAIN_ID (default: graph.py's, from
    the pid); out_dir keeps every run's directory (default: a temporary one, removed); params:
    node parameters for the graph runs ({'agent_node': {'corner_push': 0.01}}); direct_from:
    an earlier run's JSON whose direct-mode figures are taken instead of packing again;
    direct_release: how the direct-mode twin releases (DIRECT_RELEASES); policy: what both
    run (None: the demo's default, bpp_agent.policy.CELL_POLICY)."""
    from bpp_agent.graph import GraphError
    from bpp_sim.packing.sequence import load

    seeds = tuple(seeds) if seeds is not None else (SEEDS[:1] if quick else SEEDS)
    if physics_seeds is not None:
        physics_seeds = tuple(physics_seeds)
    else:
        physics_seeds = PHYSICS_SEEDS[:1] if quick else PHYSICS_SEEDS
    graph_modes = [m for m in ('sync', 'max') if m in modes]
    params = twin_params(params)
    reused = direct_from_file(direct_from, seeds, physics_seeds) if direct_from else None
    twin = direct_physics(direct_release, params)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    rows, results = [], {}
    with tempfile.TemporaryDirectory(prefix='bpp_bench_graph_') as tmp:
        tmp = Path(out_dir) if out_dir is not None else Path(tmp)
        tmp.mkdir(parents=True, exist_ok=True)
        for seed in seeds:
            path = _sequence(seed, tmp, boxes=8 if quick else None)
            boxes = len(load(path).boxes)
            chosen = chosen_policy(path, policy)
            runs = {}
            for mode in graph_modes:
                run_dir = tmp / f'{seed}_{mode}'
                try:
                    runs[mode] = _graph(path, run_dir, mode, chosen, domain_id=domain_id,
                                        params=params)
                except GraphError as exc:
                    # One failed run (a node that exits, a stall) is reported in its row; the
                    # other sequences still run.
                    runs[mode] = {'failed': str(exc)}
                _progress(f'{seed} {mode}: ' + (
                    f'utilization {runs[mode]["utilization"]:.3f}, '
                    f'{runs[mode]["wall_time_s"]:.0f} s' if 'failed' not in runs[mode]
                    else f'FAILED: {runs[mode]["failed"].splitlines()[0]}'))
            if reused:
                direct, upset = reused[seed], None
            else:
                packed = [_direct(path, s, chosen, twin, params) for s in physics_seeds]
                direct, upset = [u for u, _ in packed], [n for _, n in packed]
            _progress(f'{seed} direct{" (from " + str(direct_from) + ")" if reused else ""}: '
                      + ' / '.join(f'{u:.3f}' for u in direct)
                      + (f' (toppled or fell: {" / ".join(map(str, upset))})' if upset else ''))
            entry = {'boxes': boxes, 'policy': chosen[0], 'direct_physics': direct,
                     'direct_toppled_or_fell': upset,
                     'physics_seeds': list(physics_seeds), 'params': params or {},
                     'direct_release': ('from ' + str(direct_from)) if reused
                     else direct_release}
            for mode, s in runs.items():
                entry[mode] = dict(s) if 'failed' in s else {k: s[k] for k in SUMMARY_KEYS}
                rows.append((seed, boxes, mode, s, direct))
            if seed == seeds[0] and 'load' in modes and 'failed' not in runs['sync']:
                try:
                    loaded = _graph(path, tmp / f'{seed}_sync_loaded', 'sync', chosen,
                                    load=True, domain_id=domain_id, params=params)
                    entry['sync_under_load'] = {
                        'identical': _same(runs['sync']['outcomes'], loaded['outcomes']),
                        **{k: loaded[k] for k in SUMMARY_KEYS}}
                except GraphError as exc:
                    loaded = {'failed': str(exc)}
                    entry['sync_under_load'] = dict(loaded)
                rows.append((seed, boxes, 'sync, 2 CPU burners', loaded, direct))
            results[str(seed)] = entry
    print('| sequence (boxes) | mode | wall s | RTF | RTF arm moving | placed / reject / '
          'toppled / fell / arm failed | utilization | direct physics min / median / max | '
          'graph - median |')
    print('|---|---|---|---|---|---|---|---|---|')
    unaccounted = []
    for seed, boxes, mode, s, direct in rows:
        d = np.asarray(direct)
        spread = f'{d.min():.3f} / {np.median(d):.3f} / {d.max():.3f}'
        if 'failed' in s:
            why = s['failed'].splitlines()[0].replace('|', '/')
            print(f'| {seed} ({boxes}) | {mode} | failed: {why} | | | | | {spread} | |')
            continue
        print(f'| {seed} ({boxes}) | {mode} | {s["wall_time_s"]:.0f} | '
              f'{s["realtime_factor"]:.2f} | {s["realtime_factor_arm_moving"]:.2f} | '
              f'{s["placed"]} / {s["reject_lane"]} / {s["toppled"]} / {s["fallen"]} / '
              f'{s["arm_failed"]} | '
              f'{s["utilization"]:.3f} | {spread} | '
              f'{s["utilization"] - np.median(d):+.3f} |')
        if not s['all_accounted']:
            unaccounted.append(f'{seed} {mode}')
    # Every parcel that arrived has exactly one outcome, or the run says which did not.
    print('every parcel that arrived has one outcome: '
          + ('yes' if not unaccounted else f'NO in {", ".join(unaccounted)}'))
    if 'load' in modes:
        first = results[str(seeds[0])].get('sync_under_load', {})
        verdict = ('not run (the sync run failed)' if not first
                   else f'failed: {first["failed"]}' if 'failed' in first
                   else 'yes' if first['identical'] else 'NO')
        print(f'sync run beside two CPU-bound processes: outcome of every parcel identical to '
              f'the idle run: {verdict}')
    summaries = {}
    for mode in graph_modes:
        done = [e for e in results.values() if 'failed' not in e[mode]]
        summaries[mode] = spread_summary([e[mode]['utilization'] for e in done],
                                         [e['direct_physics'] for e in done])
        summaries[mode]['failed'] = len(results) - len(done)
        print(summary_line(mode, summaries[mode], summaries[mode]['failed']))
    results['summary'] = summaries
    return results
