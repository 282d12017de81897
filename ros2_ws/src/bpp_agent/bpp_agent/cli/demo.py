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

DEFAULT_BOXES = 30
DEFAULT_SEED = 7


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--sequence', metavar='FILE',
                        help=f'sequence file (.json/.csv); default: a {DEFAULT_BOXES}-parcel '
                             f'metric cut sequence (seed {DEFAULT_SEED}) written under --out')
    parser.add_argument('--policy', default=None,
                        help='dqn or a heuristic (default: dqn when a checkpoint is shipped, '
                             'else dbl)')
    parser.add_argument('--checkpoint', default='', help='DQN checkpoint (default: shipped)')
    parser.add_argument('--out', required=True, metavar='DIR', help='output directory')
    parser.add_argument('--timeout', type=float, default=1200.0,
                        help='seconds before the episode is given up (default 1200)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID for the graph (default: one from the pid)')
    parser.add_argument('--time-scale', type=float, default=1.0,
                        help='simulated seconds per wall second the cell aims for (default 1)')
    parser.add_argument('--no-bag', action='store_true', help='do not record the bag')
    parser.add_argument('--go-on', action='store_true',
                        help='a box that fits nowhere does not end the episode')


def default_sequence(out: Path) -> Path:
    """The first DEFAULT_BOXES parcels of a metric cut (support order), saved under out."""
    from bpp_sim.packing import datasets, sequence as seqio

    full = datasets.generate('metric-cut', DEFAULT_SEED)
    seq = seqio.Sequence(full.container, full.boxes[:DEFAULT_BOXES], full.unit,
                         {**full.meta, 'seed': DEFAULT_SEED,
                          'note': f'first {DEFAULT_BOXES} of {len(full.boxes)} parcels'})
    path = out / 'sequence.json'
    seqio.save(seq, path)
    return path


def dqn_grid_problem(checkpoint: str, grid: tuple[int, int]) -> str:
    """Why the DQN checkpoint cannot drive this container ('' when it can): the Q-network's
    input is the heightmap, so its grid must be the container's."""
    try:
        from bpp_agent.dqn.checkpoint import default_checkpoint, grid_mismatch, load_policy
        path = checkpoint or default_checkpoint(grid)
        _, config, _ = load_policy(path)
    except Exception as exc:  # no torch, no shipped checkpoint, unreadable file
        return f'no usable DQN checkpoint ({exc})'
    return grid_mismatch(path, config, grid)


def choose_policy(requested: str | None, checkpoint: str, grid: tuple[int, int]) -> str:
    """The policy to run: as asked; by default dqn when its checkpoint fits, else dbl."""
    from bpp_agent.cli import CommandError

    if requested and requested != 'dqn':
        return requested
    problem = dqn_grid_problem(checkpoint, grid)
    if not problem:
        return 'dqn'
    if requested == 'dqn':
        raise CommandError(problem)
    print(f'demo: {problem}; using the dbl heuristic instead')
    return 'dbl'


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
        path = default_sequence(out)
        container = seqio.load(path).container
    from bpp_sim.packing.container import ContainerSpec

    grid = ContainerSpec.from_metres(tuple(float(c) for c in container), 0.01).shape
    policy = choose_policy(args.policy, args.checkpoint, grid)
    cfg = DemoConfig(out_dir=out, sequence_file=path.resolve(), policy=policy,
                     checkpoint=args.checkpoint, domain_id=args.domain_id,
                     timeout_s=args.timeout, record_bag=not args.no_bag,
                     time_scale=args.time_scale, stop_on_no_fit=not args.go_on,
                     container_size=tuple(float(c) for c in container))
    print(f'demo: {path} with policy {policy}')
    try:
        summary = run_graph(cfg)
    except GraphError as exc:
        print(f'demo: FAILED: {exc}')
        print(f'demo: partial results in {out}')
        return 1
    keys = ('arrived', 'placed', 'rejected', 'fallen', 'toppled', 'arm_failed', 'not_arrived',
            'all_accounted', 'utilization', 'cycle_time_s_mean', 'decision_ms_median',
            'height_error_mm_mean', 'realtime_factor', 'depth_rate_hz', 'wall_time_s')
    width = max(len(k) for k in keys)
    for k in keys:
        v = summary.get(k)
        print(f'  {k:<{width}}  {v:.3f}' if isinstance(v, float) else f'  {k:<{width}}  {v}')
    print(f'demo: wrote {out}/summary.json, placements.json, final.png, bag/')
    return 0 if summary['all_accounted'] else 1
