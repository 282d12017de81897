"""`bpp bench`: print the speed and quality figures of every part of the cell.

Each section is a library module's `bench(quick: bool) -> dict` that prints its own table and
returns the figures (so `--json` can save them). Targets are checked here, never in timed tests.
"""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path
import time

HELP = 'print speed and quality benchmarks (core, physics, arm, dqn, graph)'

SECTIONS: dict[str, str] = {
    'core': 'bpp_sim.packing.bench',
    'physics': 'bpp_sim.physics.bench',
    'arm': 'bpp_arm.bench',
    'dqn': 'bpp_agent.dqn.bench',
    'graph': 'bpp_agent.graph_bench',
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('sections', nargs='*', metavar='SECTION',
                        help=f'which to run: {", ".join(SECTIONS)} (default: all)')
    parser.add_argument('--quick', action='store_true',
                        help='fewer sequences and repetitions: a smoke run, not the figures')
    parser.add_argument('--json', metavar='FILE', help='also write every figure to FILE')
    graph = parser.add_argument_group('graph section')
    seeds = graph.add_mutually_exclusive_group()
    seeds.add_argument('--seeds', metavar='S,S-S',
                       help='metric-cut sequence seeds, e.g. 1000101,1000102 or 1000101-1000110 '
                            '(default: 7,1000001,1000002)')
    seeds.add_argument('--sequences', type=int, metavar='N',
                       help='N unseen sequences from seed 1000101 (graph_bench.UNSEEN_SEED0)')
    graph.add_argument('--physics-seeds', metavar='S,S-S',
                       help='direct-mode placement-error seeds (default: 0,1,2)')
    graph.add_argument('--modes', metavar='M,M',
                       help='graph runs: sync, max, load (sync again beside two CPU-bound '
                            'processes); default all three. `sync` alone: only the '
                            'utilization comparison')
    graph.add_argument('--domain-id', type=int, metavar='ID',
                       help='ROS_DOMAIN_ID of the graph runs (default: one from the pid)')
    graph.add_argument('--runs-dir', metavar='DIR',
                       help='keep every graph run\'s directory (summary, outcomes, node logs) '
                            'under DIR (default: a temporary directory, removed)')
    graph.add_argument('--param', action='append', metavar='NODE.NAME=VALUE',
                       help='a node parameter for the graph runs, e.g. '
                            'agent_node.corner_push=0.01 (repeatable)')
    graph.add_argument('--direct-release', choices=('env', 'arm', 'arm-jitter'),
                       help='how the direct-mode twin releases: env (default: its 5 mm / 1 deg '
                            'placement error and 1 cm lean), arm (as the simulated arm sets a '
                            'box down: where planned, the agent\'s release height and lean) or '
                            'arm-jitter (arm with 0.5 mm of placement error: the seeds\' spread '
                            'is what millimetres alone do)')
    graph.add_argument('--policy', metavar='NAME',
                       help='what the graph and the twin run: ppo, dqn or a heuristic '
                            '(default: the demo\'s, ppo)')
    graph.add_argument('--direct-from', metavar='FILE',
                       help='take the direct-mode figures from an earlier run\'s --json (same '
                            'seeds and placement-error seeds) instead of packing again')


def graph_options(args: argparse.Namespace) -> dict:
    """The graph section's keyword arguments from the flags given (none: its defaults)."""
    from bpp_agent.cli import CommandError
    from bpp_agent import graph_bench

    options: dict = {}
    try:
        if args.seeds is not None:
            options['seeds'] = graph_bench.parse_seeds(args.seeds)
        if args.physics_seeds is not None:
            options['physics_seeds'] = graph_bench.parse_seeds(args.physics_seeds)
        if args.modes is not None:
            options['modes'] = graph_bench.parse_modes(args.modes)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    if args.sequences is not None:
        if args.sequences < 1:
            raise CommandError('--sequences needs at least 1')
        start = graph_bench.UNSEEN_SEED0
        options['seeds'] = tuple(range(start, start + args.sequences))
    if args.domain_id is not None:
        from bpp_agent.graph import MAX_DOMAIN_ID
        # Caught here, not as a failure of every run.
        if not 0 <= args.domain_id <= MAX_DOMAIN_ID:
            raise CommandError(f'--domain-id {args.domain_id} is out of range: use 0 to '
                               f'{MAX_DOMAIN_ID}')
        options['domain_id'] = args.domain_id
    if args.runs_dir is not None:
        options['out_dir'] = Path(args.runs_dir)
    if args.param:
        try:
            options['params'] = graph_bench.parse_node_params(args.param)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
    if args.direct_release is not None:
        options['direct_release'] = args.direct_release
    if args.policy is not None:
        from bpp_agent.policy import policy_names
        if args.policy not in policy_names():
            raise CommandError(f'--policy {args.policy}: unknown; choose from '
                               f'{", ".join(policy_names())}')
        options['policy'] = args.policy
    if args.direct_from is not None:
        if not Path(args.direct_from).is_file():
            raise CommandError(f'--direct-from {args.direct_from}: no such file')
        quick = bool(getattr(args, 'quick', False))
        seeds = options.get('seeds', graph_bench.SEEDS[:1] if quick else graph_bench.SEEDS)
        physics = options.get('physics_seeds', graph_bench.PHYSICS_SEEDS[:1] if quick
                              else graph_bench.PHYSICS_SEEDS)
        try:
            graph_bench.direct_from_file(Path(args.direct_from), seeds, physics)
        except (ValueError, OSError) as exc:
            raise CommandError(f'--direct-from: {exc}') from None
        options['direct_from'] = Path(args.direct_from)
    return options


def run(args: argparse.Namespace) -> int:
    from bpp_agent.cli import CommandError

    names = args.sections or list(SECTIONS)
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise CommandError(f'unknown section(s) {", ".join(unknown)}; '
                           f'choose from {", ".join(SECTIONS)}')
    graph = graph_options(args)
    if graph and 'graph' not in names:
        # Flags a run would silently ignore are a mistake in the command.
        raise CommandError('--seeds, --sequences, --physics-seeds, --modes, --domain-id, '
                           '--runs-dir, --param, --direct-release, --policy and --direct-from '
                           'are options of the graph section: add `graph`')
    results = {}
    for name in names:
        try:
            module = importlib.import_module(SECTIONS[name])
        except ModuleNotFoundError as exc:
            # Only a section that does not exist yet is reported as such, never a broken import.
            if not SECTIONS[name].startswith(str(exc.name)):
                raise
            raise CommandError(f'bench section {name!r} is not built yet ({SECTIONS[name]})')
        print(f'== bpp bench {name}' + (' (quick)' if args.quick else ''))
        start = time.perf_counter()
        results[name] = module.bench(quick=args.quick, **(graph if name == 'graph' else {}))
        print(f'== {name}: {time.perf_counter() - start:.1f} s\n')
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(results, f, indent=2, default=float)
    return 0
