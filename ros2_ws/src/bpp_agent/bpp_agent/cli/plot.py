"""`bpp plot`: the learning curve of one or more training runs as a PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = 'plot learning curves (rolling utilization) of training runs as a PNG'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('runs', nargs='+', metavar='RUN',
                        help='run directories (with train.csv) or train.csv files; '
                             'LABEL=PATH sets the legend label')
    parser.add_argument('--out', required=True, metavar='PNG', help='image to write')
    parser.add_argument('--x', choices=('hours', 'steps'), default='hours',
                        help='x axis: wall-clock hours or environment steps')
    parser.add_argument('--floor', type=float, default=0.70,
                        help='draw a target line at this utilization (0 = none)')
    parser.add_argument('--title', default='learning curve')
    parser.add_argument('--greedy', type=int, default=0, metavar='N',
                        help='also plot each run\'s policy snapshots (RUN/snapshots/) packing '
                             'N held-out sequences greedily (cached in RUN/greedy.csv)')
    parser.add_argument('--ppo-hole-weight', type=float, nargs='+', metavar='W',
                        help='with --greedy, PPO snapshots score logit - W * hole volume; '
                             'several W draw one greedy curve each (default: '
                             'bpp_agent.ppo.policy.HOLE_WEIGHT)')


def _load(path: Path) -> dict:
    import numpy as np

    from bpp_agent.cli import CommandError

    csv_path = path / 'train.csv' if path.is_dir() else path
    if not csv_path.is_file():
        raise CommandError(f'no training log at {csv_path}')
    data = np.genfromtxt(csv_path, delimiter=',', names=True)
    if data.size < 2:
        raise CommandError(f'{csv_path} has fewer than two episodes')
    return {n: np.atleast_1d(data[n]) for n in data.dtype.names}


def run(args: argparse.Namespace) -> int:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from bpp_agent.cli import CommandError

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for spec in args.runs:
        label, _, path = spec.rpartition('=')
        path = Path(path)
        log = _load(path)
        x = log['wall_s'] / 3600 if args.x == 'hours' else log['global_step']
        suffix = ', training episodes (rolling mean)' if args.greedy else ''
        line, = ax.plot(x, log['rolling_utilization'], label=f'{label or path.name}{suffix}')
        weights = (args.ppo_hole_weight or [None]) if args.greedy else []
        for k, weight in enumerate(weights):
            from bpp_agent.learning_curve import greedy_curve
            try:
                rows = greedy_curve(path if path.is_dir() else path.parent, args.greedy,
                                    hole_weight=weight)
            except (FileNotFoundError, ValueError) as exc:
                raise CommandError(str(exc)) from None
            gx = [r['wall_s'] / 3600 if args.x == 'hours' else r['global_step'] for r in rows]
            variant = f', {rows[0]["variant"]}' if rows[0]['variant'] else ''
            ax.plot(gx, [r['utilization'] for r in rows], ('o--', 's:', '^-.')[k % 3],
                    color=line.get_color(), label=f'{label or path.name}, greedy on '
                    f'{args.greedy} held-out sequences{variant}')
    if args.floor:
        ax.axhline(args.floor, color='grey', ls='--', lw=1, label=f'floor {args.floor:.0%}')
    ax.set_xlabel('wall-clock hours' if args.x == 'hours' else 'environment steps (boxes)')
    ax.set_ylabel('mean utilization' if args.greedy else
                  'rolling mean utilization (training episodes)')
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f'wrote {args.out}')
    return 0
