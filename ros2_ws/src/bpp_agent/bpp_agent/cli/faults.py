"""`bpp faults`: the fault-injection matrix over the running graph, as a printed table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = 'inject faults into the running graph, one scenario each, and print what held'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from bpp_agent.faults import SCENARIOS

    parser.add_argument('--scenario', nargs='+', metavar='NAME', default=None,
                        help=f'scenarios to run (default: all): {", ".join(SCENARIOS)}')
    parser.add_argument('--fast', action='store_true',
                        help='only the fast subset (the one make test runs)')
    parser.add_argument('--out', required=True, metavar='DIR',
                        help='output directory: one run directory per scenario, faults.md, '
                             'faults.json')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='first ROS_DOMAIN_ID (default: one from the pid)')


def run(args: argparse.Namespace) -> int:
    from bpp_agent.cli import CommandError
    from bpp_agent.faults import run_matrix, SCENARIOS, table

    names = args.scenario or [n for n, s in SCENARIOS.items() if s.fast or not args.fast]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        rows = run_matrix(names, out, args.domain_id)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    text = table(rows)
    print(text)
    (out / 'faults.md').write_text(text + '\n')
    (out / 'faults.json').write_text(json.dumps(rows, indent=1) + '\n')
    held = sum(r['held'] for r in rows)
    print(f'faults: {held} of {len(rows)} scenarios held; {out}/faults.md')
    return 0 if held == len(rows) else 1
