"""`bpp demo`: run the whole node graph (conveyor, cell, arm, agent) on one sequence.

Each node is its own process in a ROS domain of its own with loopback discovery; the run's
topics go to a rosbag2 MCAP bag. Writes under --out: summary.json, placements.json (the pack
format), outcomes.json, final.png, params.yaml, bag/ and logs/.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = 'run the packing cell node graph end to end on one sequence and print the summary'

DEFAULT_SEED = 7
DEFAULT_MAX_NO_FIT = 10


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--sequence', metavar='FILE',
                        help=f'sequence file (.json/.csv); default: a whole metric cut of the '
                             f'container (seed {DEFAULT_SEED}, known optimum 100%%) written '
                             f'under --out')
    parser.add_argument('--policy', default=None,
                        help='ppo, dqn or a heuristic (default: ppo when a shipped checkpoint '
                             'was trained for the cell, else dbl)')
    parser.add_argument('--checkpoint', default='',
                        help='learnt policy checkpoint (default: the shipped one trained for '
                             'the cell\'s grid, rule, orientations and candidates)')
    parser.add_argument('--out', required=True, metavar='DIR', help='output directory')
    parser.add_argument('--timeout', type=float, default=1800.0,
                        help='wall seconds before the episode is given up (default 1800)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID for the graph (default: one from the pid)')
    parser.add_argument('--time-scale', default='sync', type=_time_mode,
                        help='sync (default: the world waits for every decision, goal and '
                             'parcel; reproducible), max (as fast as the CPU allows) or a '
                             'number of simulated seconds per wall second (1 = real time, '
                             'for watching)')
    parser.add_argument('--depth-rate', type=float, default=None, metavar='HZ',
                        help='depth images per simulated second besides the one per decision '
                             '(default: 0 in sync and max, 6 at a numeric time scale)')
    parser.add_argument('--no-bag', action='store_true', help='do not record the bag')
    parser.add_argument('--stop-on-no-fit', action='store_true',
                        help="end at the first box that fits nowhere (the literature's "
                             'protocol); default: send it to the reject lane and go on')
    parser.add_argument('--max-no-fit', type=int, default=DEFAULT_MAX_NO_FIT, metavar='N',
                        help=f'end after N boxes in a row fit nowhere (default '
                             f'{DEFAULT_MAX_NO_FIT}; 0: run the sequence to its end)')
    parser.add_argument('--containers', type=int, default=1, metavar='N',
                        help='containers in the cell, each with its own camera (default 1; '
                             'the layout reaches 2 of the default size)')
    parser.add_argument('--cuts', type=int, default=None, metavar='K',
                        help='the default sequence: K whole metric cuts of the container one '
                             'after another, a stream of K containers\' worth (default 1, or 3 '
                             'with --containers 2 or more)')
    parser.add_argument('--change', choices=('none', 'no-fit'), default=None,
                        help='when a full container is closed and replaced by an empty one: '
                             'none, or no-fit (a parcel fits in no container: the fullest is '
                             'changed and the parcel tried again). Default: no-fit with '
                             '--containers 2 or more, else none (the reject lane)')
    parser.add_argument('--change-idle', type=int, default=0, metavar='K',
                        help='also change a used container that took none of the last K '
                             'parcels (0: off)')
    parser.add_argument('--change-fill', type=float, default=0.0, metavar='F',
                        help='also change a container once its packed volume reaches F of its '
                             'own (0: off)')


def _time_mode(text: str) -> str:
    from bpp_sim.sim_time import TimeMode

    try:
        return str(TimeMode.parse(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def default_sequence(out: Path, cuts: int = 1) -> Path:
    """Whole metric cuts of the default container (each in support order; seeds 7, 8, ...),
    one after another, saved under out: a stream of `cuts` containers' worth."""
    from dataclasses import replace

    from bpp_sim.packing import datasets, sequence as seqio

    parts = [datasets.generate('metric-cut', DEFAULT_SEED + k) for k in range(cuts)]
    boxes = []
    for k, part in enumerate(parts):
        # Ids stay unique across cuts (each cut numbers its own boxes).
        boxes += [b if cuts == 1 else replace(b, id=f'c{k}-{b.id}') for b in part.boxes]
    first = parts[0]
    seq = seqio.Sequence(first.container, boxes, first.unit,
                         {**first.meta, 'seed': DEFAULT_SEED, 'cuts': cuts})
    path = out / 'sequence.json'
    seqio.save(seq, path)
    return path


def choose_policy(requested: str | None, checkpoint: str, grid: tuple[int, int]
                  ) -> tuple[str, str]:
    """(policy, checkpoint) to run, decided before any node starts: as asked, a learnt policy
    with the checkpoint trained for the agent node's setting (CommandError naming the shipped
    ones otherwise); by default the cell's learnt policy (CELL_POLICY) when a shipped
    checkpoint fits, else its heuristic fallback."""
    from bpp_agent.cli import CommandError
    from bpp_agent.graph import AGENT_SETTING
    from bpp_agent.policy import CELL_FALLBACK, CELL_POLICY, policy_for_setting

    try:
        name, path, note = policy_for_setting(
            requested or CELL_POLICY, checkpoint or None, grid,
            fallback=None if requested else CELL_FALLBACK, **AGENT_SETTING)
    except (ValueError, FileNotFoundError) as exc:   # CheckpointError is a ValueError
        raise CommandError(str(exc)) from None
    if note:
        print(f'demo: {note}')
    elif path:
        print(f'demo: {name} checkpoint {path}')
    return name, path


def run(args: argparse.Namespace) -> int:
    from bpp_agent.cli import CommandError
    from bpp_agent.graph import DemoConfig, GraphError, run_graph
    from bpp_sim.packing import sequence as seqio

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.sequence:
        path = Path(args.sequence)
        if not path.exists():
            raise CommandError(f'sequence file {path} does not exist')
        if path.suffix.lower() not in ('.json', '.csv'):
            raise CommandError(f'sequence file {path}: use .json or .csv')
        try:
            container = seqio.load(path).container
        except seqio.SequenceError as exc:
            # Bad boxes are the cell's to reject (and count); a bad file is not.
            if path.suffix.lower() != '.json' or 'box ' not in str(exc):
                raise CommandError(str(exc)) from None
            container = json.loads(path.read_text())['container']['size']
    else:
        cuts = args.cuts if args.cuts is not None else (3 if args.containers > 1 else 1)
        if cuts < 1:
            raise CommandError(f'--cuts must be >= 1, got {cuts}')
        path = default_sequence(out, cuts)
        container = seqio.load(path).container
    from bpp_arm.layout import container_origins

    try:   # the cell's layout: as many containers as the arm reaches, before any node starts
        container_origins(args.containers, tuple(float(c) for c in container))
    except ValueError as exc:
        raise CommandError(f'--containers {args.containers}: {exc}') from None
    change = args.change or ('no-fit' if args.containers > 1 else 'none')
    if args.change_idle < 0 or not 0.0 <= args.change_fill <= 1.0:
        raise CommandError(f'--change-idle must be >= 0 and --change-fill in [0, 1], got '
                           f'{args.change_idle} and {args.change_fill}')
    from bpp_sim.packing.container import ContainerSpec

    grid = ContainerSpec.from_metres(tuple(float(c) for c in container), 0.01).shape
    policy, checkpoint = choose_policy(args.policy, args.checkpoint, grid)
    cfg = DemoConfig(out_dir=out, sequence_file=path.resolve(), policy=policy,
                     checkpoint=checkpoint, domain_id=args.domain_id,
                     timeout_s=args.timeout, record_bag=not args.no_bag,
                     time_scale=args.time_scale, depth_rate=args.depth_rate,
                     stop_on_no_fit=args.stop_on_no_fit,
                     max_consecutive_no_fit=max(0, args.max_no_fit),
                     container_size=tuple(float(c) for c in container),
                     n_containers=args.containers, change_on_no_fit=change == 'no-fit',
                     change_idle_arrivals=args.change_idle,
                     change_fill_level=args.change_fill)
    print(f'demo: {path} with policy {policy}')
    try:
        summary = run_graph(cfg)
    except GraphError as exc:
        print(f'demo: FAILED: {exc}')
        print(f'demo: partial results in {out}')
        return 1
    keys = ('time_mode', 'sequence_boxes', 'arrived', 'placed', 'rejected', 'reject_lane',
            'fallen', 'toppled', 'arm_failed', 'arm_failed_collision', 'arm_contacts',
            'not_arrived', 'all_accounted', 'utilization',
            'sequence_fill', 'utilization_of_optimum', 'cycle_time_s_mean',
            'cycle_wall_s_mean', 'decision_ms_median', 'height_error_mm_mean',
            'realtime_factor', 'realtime_factor_arm_moving', 'depth_rate_hz', 'wall_time_s')
    if args.containers > 1 or summary.get('containers_closed'):
        keys += ('n_containers', 'containers_used', 'containers_closed',
                 'closed_utilization_mean', 'used_utilization_mean',
                 'closed_per_1000_parcels', 'containers_optimum')
    width = max(len(k) for k in keys)
    for k in keys:
        v = summary.get(k)
        print(f'  {k:<{width}}  {v:.3f}' if isinstance(v, float) else f'  {k:<{width}}  {v}')
    print(f'demo: wrote {out}/summary.json, placements.json, final.png, bag/')
    return 0 if summary['all_accounted'] else 1
