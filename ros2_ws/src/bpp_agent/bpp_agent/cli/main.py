"""Entry point of the `bpp` command.

Each subcommand lives in its own module under bpp_agent.cli and is imported only when it is
run, so `bpp --help` stays fast and a missing heavy dependency (torch, pybullet) only affects
the commands that need it. A subcommand module provides:

    HELP: str                                   one line for `bpp --help`
    def add_arguments(parser) -> None           its flags
    def run(args) -> int                        the exit code
"""

from __future__ import annotations

import argparse
import importlib
import sys

from bpp_agent.cli import CommandError

# name -> module under bpp_agent.cli. Order is the order of `bpp --help`.
COMMANDS: dict[str, str] = {
    'pack': 'pack',
    'datasets': 'datasets',
    'bench': 'bench',
    'train': 'train',
    'eval': 'evaluate',
    'plot': 'plot',
    'render': 'render',
    'arm': 'arm',
    'demo': 'demo',
    'faults': 'faults',
    'record': 'record',
    'echo': 'echo',
}


def _available() -> dict[str, object]:
    """Import every subcommand module that exists; a missing one is left out of --help."""
    modules = {}
    for name, module in COMMANDS.items():
        try:
            modules[name] = importlib.import_module(f'bpp_agent.cli.{module}')
        except ModuleNotFoundError as exc:
            # Only hide the command when the module itself is missing, never a broken import
            # inside it.
            if exc.name != f'bpp_agent.cli.{module}':
                raise
    return modules


def build_parser(modules: dict[str, object]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='bpp',
        description='bpp cell: online 3D bin packing with a UR10, a depth camera and a DQN.',
    )
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, module in modules.items():
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    modules = _available()
    parser = build_parser(modules)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._module.run(args) or 0)
    except CommandError as exc:
        print(f'bpp {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'bpp {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
