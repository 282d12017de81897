"""`bpp datasets`: generate benchmark sequence files from a seed."""

from __future__ import annotations

import argparse

HELP = ('generate sequence files (rs125, aaai-rs, cut-1, cut-2, metric-cut), or convert a '
        'published test set (import-cdrl FILE.pt)')
IMPORTERS = ('import-cdrl',)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('name', nargs='?', help='dataset (omit with --list), or import-cdrl')
    parser.add_argument('file', nargs='?', metavar='FILE',
                        help='import-cdrl: a CDRL test-set file (e.g. its dataset/cut_2.pt)')
    parser.add_argument('--list', action='store_true', help='list the datasets')
    parser.add_argument('--count', type=int, default=1, help='how many sequences')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of the first sequence; sequence i uses seed + i')
    parser.add_argument('--length', type=int, default=150,
                        help='boxes per sequence (rs125, aaai-rs; cuts have what they cut)')
    parser.add_argument('--container', nargs=3, type=float, default=(1.2, 0.8, 0.8),
                        metavar=('L', 'W', 'H'), help='metric-cut container, metres')
    parser.add_argument('--resolution', type=float, default=0.01,
                        help='metric-cut lattice, metres')
    parser.add_argument('--order', default='support', choices=['support', 'z', 'random'],
                        help='metric-cut arrival order')
    parser.add_argument('--format', default='json', choices=['json', 'csv'])
    parser.add_argument('--out', default='.', help='output directory')


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from bpp_agent.cli import CommandError
    from bpp_sim.packing import datasets
    from bpp_sim.packing.sequence import save

    if args.list or not args.name:
        for name, fn in datasets.GENERATORS.items():
            print(f'{name:12s} {(fn.__doc__ or "").strip().splitlines()[0]}')
        print(f'{"import-cdrl":12s} convert a CDRL test-set file: bpp datasets import-cdrl '
              f'FILE.pt --out DIR')
        return 0 if args.list else 2
    if args.name == 'import-cdrl':
        return import_cdrl(args)
    if args.file:
        raise CommandError(f'a file is only read by {", ".join(IMPORTERS)}, not by '
                           f'{args.name}')
    if args.name not in datasets.GENERATORS:
        raise CommandError(f'unknown dataset {args.name!r}; choose from '
                           f'{", ".join(datasets.GENERATORS)}')
    if args.count < 1:
        raise CommandError('--count must be at least 1')
    if args.length < 1:
        raise CommandError('--length must be at least 1')
    kwargs = {}
    if args.name in ('rs125', 'aaai-rs'):
        kwargs['n'] = args.length
    if args.name == 'metric-cut':
        kwargs = {'container': tuple(args.container), 'resolution': args.resolution,
                  'order': args.order}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i in range(args.count):
        try:
            seq = datasets.generate(args.name, args.seed + i, **kwargs)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        save(seq, out / f'{args.name}-{args.seed + i:05d}.{args.format}')
    print(f'wrote {args.count} {args.name} sequence(s) to {out}/')
    return 0


def import_cdrl(args: argparse.Namespace) -> int:
    """One sequence file per sequence of a CDRL test set, DIR/STEM-NNNNN.json (10x10x10)."""
    from pathlib import Path

    from bpp_agent.cli import CommandError
    from bpp_sim.packing.external import load_cdrl
    from bpp_sim.packing.sequence import save

    if not args.file:
        raise CommandError('import-cdrl needs the test-set file: bpp datasets import-cdrl '
                           'FILE.pt --out DIR')
    try:
        sequences = load_cdrl(args.file)
    except (FileNotFoundError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(args.file).stem
    for i, seq in enumerate(sequences):
        save(seq, out / f'{stem}-{i:05d}.{args.format}')
    boxes = [len(s.boxes) for s in sequences]
    print(f'wrote {len(sequences)} sequence(s) of {min(boxes)}-{max(boxes)} boxes from '
          f'{args.file} to {out}/')
    return 0
