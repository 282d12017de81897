"""`bpp bench`: print the speed and quality figures of every part of the cell.

Each section is a library module's `bench(quick: bool) -> dict` that prints its own table and
returns the figures (so `--json` can save them). Targets are checked here, never in timed tests.
"""

from __future__ import annotations

import argparse
import importlib
import json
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


def run(args: argparse.Namespace) -> int:
    from bpp_agent.cli import CommandError

    names = args.sections or list(SECTIONS)
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise CommandError(f'unknown section(s) {", ".join(unknown)}; '
                           f'choose from {", ".join(SECTIONS)}')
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
        results[name] = module.bench(quick=args.quick)
        print(f'== {name}: {time.perf_counter() - start:.1f} s\n')
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(results, f, indent=2, default=float)
    return 0
