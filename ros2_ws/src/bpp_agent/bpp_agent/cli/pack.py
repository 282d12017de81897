"""`bpp pack`: pack sequence files with a policy and write placements files."""

from __future__ import annotations

import argparse

HELP = 'pack sequence files (JSON or CSV) with a policy; write placements files'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from bpp_sim.packing.candidates import GENERATORS, ORIENTATIONS
    from bpp_sim.packing.env import MULTI_MODES, PackingConfig
    from bpp_sim.packing.stability import RULES

    d = PackingConfig()
    parser.add_argument('--sequence', nargs='+', required=True, metavar='FILE',
                        help='sequence files (.json, or .csv with id,l,w,h[,mass])')
    parser.add_argument('--policy', required=True,
                        help='random, first-fit, dbl, hm, best-fit, bin-first-fit, '
                             'bin-next-fit, bin-worst-fit, dqn, ppo')
    parser.add_argument('--checkpoint', help='model file for --policy dqn or ppo')
    parser.add_argument('--ppo-hole-weight', type=float, metavar='W',
                        help='--policy ppo: score = logit - W * hole volume in cells (default: '
                             'bpp_agent.ppo.policy.HOLE_WEIGHT; 0: the bare actor)')
    parser.add_argument('--env', default='structured', choices=['structured', 'physics'])
    parser.add_argument('--orientations', default=d.orientations, choices=list(ORIENTATIONS))
    parser.add_argument('--stability', default=d.stability, choices=list(RULES))
    parser.add_argument('--support-ratio', type=float, default=d.support_ratio,
                        help='fraction of the base that must rest on something '
                             '(--stability support-ratio)')
    parser.add_argument('--lookahead', type=int, default=d.lookahead, metavar='K',
                        help='boxes visible after the current one')
    parser.add_argument('--candidates', default=d.candidates, choices=list(GENERATORS),
                        help='candidate generator (corners: the paper)')
    parser.add_argument('--max-candidates', type=int, default=None, metavar='N')
    parser.add_argument('--resolution', type=float, default=d.resolution, metavar='M',
                        help='metres per cell for metric sequences (default %(default)s)')
    parser.add_argument('--placement-margin', type=float, default=d.placement_margin,
                        metavar='M',
                        help='metres added to a metric box\'s length and width before rounding '
                             'up to cells: the clearance the arm places with (the agent '
                             'node\'s placement_margin; default %(default)s)')
    parser.add_argument('--containers', type=int, default=1, metavar='N',
                        help='number of containers (with --multi-container)')
    parser.add_argument('--multi-container', default=None, choices=list(MULTI_MODES),
                        help='default: off for one container, sequential for several')
    parser.add_argument('--on-unplaceable', default=d.on_unplaceable, choices=['end', 'skip'],
                        help='end the episode at the first box that fits nowhere, or skip it')
    parser.add_argument('--container', nargs=3, type=float, metavar=('L', 'W', 'H'),
                        help='container size for CSV files without a "# container:" line')
    parser.add_argument('--unit', choices=['cells', 'm'], help='unit of CSV files')
    parser.add_argument('--seed', type=int, default=0, help='for random policies')
    parser.add_argument('--out', required=True, metavar='PATH',
                        help='output file (one input) or directory (several inputs)')


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from bpp_agent.cli import CommandError
    from bpp_agent.policy import LEARNT, learnt_checkpoint, make_policy
    from bpp_agent.runner import pack_sequence
    from bpp_sim.packing.env import PackingConfig
    from bpp_sim.packing.sequence import SequenceError, load

    inputs = [Path(p) for p in args.sequence]
    out = Path(args.out)
    several = len(inputs) > 1 or out.is_dir()
    if several:
        names = [p.with_suffix('.json').name for p in inputs]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise CommandError(f'inputs share output names {", ".join(dupes)}; '
                               f'pack them in separate runs')
        if out.exists() and not out.is_dir():
            raise CommandError(f'--out {out} must be a directory with several inputs')
        targets = [out / n for n in names]
    else:
        targets = [out]
    container = tuple(args.container) if args.container else None
    try:
        sequences = [load(p, container, args.unit) for p in inputs]
    except SequenceError as exc:
        raise CommandError(str(exc)) from None
    multi = args.multi_container or ('off' if args.containers == 1 else 'sequential')
    try:
        config = PackingConfig(stability=args.stability, support_ratio=args.support_ratio,
                               orientations=args.orientations, lookahead=args.lookahead,
                               candidates=args.candidates, max_candidates=args.max_candidates,
                               n_containers=args.containers, multi_container=multi,
                               on_unplaceable=args.on_unplaceable, resolution=args.resolution,
                               placement_margin=args.placement_margin)
        kwargs = {}
        if args.policy in LEARNT:
            from bpp_sim.packing.env import container_spec
            grid = container_spec(sequences[0], args.resolution).size[:2]
            kwargs['checkpoint'] = learnt_checkpoint(args.policy, args.checkpoint, grid)
        if args.policy == 'random':
            kwargs['seed'] = args.seed
        if args.ppo_hole_weight is not None:
            if args.policy != 'ppo':
                raise ValueError('--ppo-hole-weight is for --policy ppo')
            kwargs['hole_weight'] = args.ppo_hole_weight
        policy = make_policy(args.policy, **kwargs)
    except (ValueError, FileNotFoundError) as exc:
        raise CommandError(str(exc)) from None
    if several:
        out.mkdir(parents=True, exist_ok=True)
    for path, seq, target in zip(inputs, sequences, targets):
        try:
            record = pack_sequence(seq, policy, args.env, config, seed=args.seed)
        except ValueError as exc:
            raise CommandError(f'{path}: {exc}') from None
        record['sequence'] = str(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(target, 'w', encoding='utf-8') as f:
            json.dump(record, f, indent=1)
            f.write('\n')
        n_un = len(record['unplaced'])
        print(f'{path} -> {target}: {len(record["placements"])} placed, {n_un} unplaced, '
              f'utilization {record["utilization"]:.1%}, decision median '
              f'{record["decision_ms"]["median"]:.2f} ms')
    return 0
