"""`bpp pack`: pack sequence files with a policy and write placements files."""

from __future__ import annotations

import argparse

HELP = 'pack sequence files (JSON or CSV) with a policy; write placements files'


# The flags a --benchmark preset may fix: parsed with default None so that a flag given
# beside a preset can be told from one left out (bpp_sim.packing.benchmarks.apply_benchmark).
PRESET_FLAGS = ('stability', 'orientations', 'candidates', 'lookahead', 'placement_margin',
                'resolution', 'containers', 'multi_container', 'on_unplaceable')


def preset_defaults() -> dict:
    """The value of each PRESET_FLAGS flag when neither it nor a preset sets it."""
    from bpp_sim.packing.env import PackingConfig

    d = PackingConfig()
    return {'stability': d.stability, 'orientations': d.orientations,
            'candidates': d.candidates, 'lookahead': d.lookahead,
            'placement_margin': d.placement_margin, 'resolution': d.resolution,
            'containers': 1, 'multi_container': None, 'on_unplaceable': d.on_unplaceable}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from bpp_sim.packing.benchmarks import BENCHMARKS
    from bpp_sim.packing.candidates import GENERATORS, ORIENTATIONS
    from bpp_sim.packing.env import MULTI_MODES
    from bpp_sim.packing.stability import RULE_NAMES

    d = preset_defaults()
    parser.add_argument('--sequence', nargs='+', required=True, metavar='FILE',
                        help='sequence files (.json, or .csv with id,l,w,h[,mass])')
    parser.add_argument('--policy', required=True,
                        help='random, first-fit, dbl, hm, best-fit, bin-first-fit, '
                             'bin-next-fit, bin-worst-fit, dqn, ppo')
    parser.add_argument('--benchmark', choices=list(BENCHMARKS),
                        help='a published setting: sets the rule, orientations, candidates, '
                             'boxes visible, one bin and the episode end, and checks each '
                             'file\'s container (docs/packing.md); a flag contradicting it is '
                             'an error')
    parser.add_argument('--checkpoint', help='model file for --policy dqn or ppo (default: '
                                             'the shipped one trained for this setting)')
    parser.add_argument('--allow-mismatch', action='store_true',
                        help='run a checkpoint trained for another rule, orientations or '
                             'candidates (without --checkpoint: the closest shipped one)')
    parser.add_argument('--ppo-hole-weight', type=float, metavar='W',
                        help='--policy ppo: score = logit - W * hole volume in cells (default: '
                             'bpp_agent.ppo.policy.HOLE_WEIGHT for a position-map checkpoint, '
                             '0 for a candidate-set one; 0: the bare actor)')
    parser.add_argument('--env', default='structured', choices=['structured', 'physics'])
    parser.add_argument('--arm', action='store_true',
                        help='--env physics: the simulated UR10 places every box (links and '
                             'tool colliding, each pick-and-place planned against the observed '
                             'stacks), and the policy chooses only what the arm can reach: '
                             'the reachability mask, then each choice planned in full before '
                             'it is taken (as the agent node does); yaw turns only')
    parser.add_argument('--orientations', choices=list(ORIENTATIONS),
                        help=f'default {d["orientations"]}')
    parser.add_argument('--stability', choices=list(RULE_NAMES),
                        help=f'default {d["stability"]} (pct is another name for stack)')
    parser.add_argument('--support-ratio', type=float, default=0.8,
                        help='fraction of the base that must rest on something '
                             '(--stability support-ratio)')
    parser.add_argument('--support-margin', type=float, default=0.0, metavar='CELLS',
                        help='com and stack: every centre of mass at least this far (cells) '
                             'inside its support (default 0: the rules as published)')
    parser.add_argument('--robot-packable', action='store_true',
                        help='offer the policy only the placements the cell\'s UR10 reaches '
                             'without a collision (metric sequences; on by default with --arm)')
    parser.add_argument('--lookahead', type=int, metavar='K',
                        help=f'boxes visible after the current one (default {d["lookahead"]})')
    parser.add_argument('--candidates', choices=list(GENERATORS),
                        help=f'candidate generator (default {d["candidates"]}: the paper)')
    parser.add_argument('--max-candidates', type=int, default=None, metavar='N')
    parser.add_argument('--resolution', type=float, metavar='M',
                        help=f'metres per cell for metric sequences (default {d["resolution"]})')
    parser.add_argument('--placement-margin', type=float, metavar='M',
                        help='metres added to a metric box\'s length and width before rounding '
                             'up to cells: the clearance the arm places with (the agent '
                             f'node\'s placement_margin; default {d["placement_margin"]})')
    parser.add_argument('--containers', type=int, metavar='N',
                        help='number of containers (with --multi-container; default 1)')
    parser.add_argument('--multi-container', choices=list(MULTI_MODES),
                        help='default: off for one container, sequential for several')
    parser.add_argument('--on-unplaceable', choices=['end', 'skip', 'close'],
                        help='end the episode at the first box that fits nowhere (the '
                             'default), skip it, or close the fullest container and open an '
                             'empty one (a stream; the output lists closed_containers)')
    parser.add_argument('--container', nargs=3, type=float, metavar=('L', 'W', 'H'),
                        help='container size for CSV files without a "# container:" line')
    parser.add_argument('--unit', choices=['cells', 'm'], help='unit of CSV files')
    parser.add_argument('--seed', type=int, default=0, help='for random policies')
    parser.add_argument('--out', required=True, metavar='PATH',
                        help='output file (one input) or directory (several inputs)')


def settings(args: argparse.Namespace) -> dict:
    """The PRESET_FLAGS values of this run (CommandError when a flag contradicts the
    preset)."""
    from bpp_agent.cli import CommandError
    from bpp_sim.packing.benchmarks import apply_benchmark

    defaults = preset_defaults()
    given = {k: getattr(args, k, None) for k in defaults}
    try:
        return apply_benchmark(args.benchmark, given, defaults)
    except ValueError as exc:
        raise CommandError(str(exc)) from None


def learnt_kwargs(name: str, checkpoint: str | None, allow_mismatch: bool,
                  grid: tuple[int, ...], values: dict) -> tuple[dict, list[str]]:
    """(make_policy's checkpoint= for a learnt policy, chosen by what it was trained for; how
    it differs from this setting when allowed to), printing which one runs."""
    from bpp_agent.policy import Setting, checkpoint_mismatch, resolve_checkpoint

    path = resolve_checkpoint(name, checkpoint, grid, values['stability'],
                              values['orientations'], values['candidates'], allow_mismatch)
    soft, _ = checkpoint_mismatch(name, path, Setting(tuple(grid[:2]), values['stability'],
                                                      values['orientations'],
                                                      values['candidates']))
    note = f' (not trained for this setting: {"; ".join(soft)})' if soft else ''
    print(f'{name}: checkpoint {path}{note}')
    return {'checkpoint': path}, soft


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from bpp_agent.cli import CommandError
    from bpp_agent.policy import LEARNT, make_policy
    from bpp_agent.runner import pack_sequence, summary_text, utilization_summary
    from bpp_sim.packing.benchmarks import check_container
    from bpp_sim.packing.env import PackingConfig
    from bpp_sim.packing.sequence import SequenceError, load

    values = settings(args)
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
        if args.benchmark:
            for path, seq in zip(inputs, sequences):
                check_container(args.benchmark, seq.container, seq.unit, str(path))
    except (SequenceError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    multi = values['multi_container'] or ('off' if values['containers'] == 1
                                          else 'sequential')
    try:
        config = PackingConfig(stability=values['stability'], support_ratio=args.support_ratio,
                               support_margin=args.support_margin,
                               robot_packable=args.robot_packable or None,
                               orientations=values['orientations'],
                               lookahead=values['lookahead'],
                               candidates=values['candidates'],
                               max_candidates=args.max_candidates,
                               n_containers=values['containers'], multi_container=multi,
                               on_unplaceable=values['on_unplaceable'],
                               resolution=values['resolution'],
                               placement_margin=values['placement_margin'],
                               extra={'physics': {'arm': True}} if args.arm else {})
        if args.arm and args.env != 'physics':
            raise ValueError('--arm is for --env physics')
        kwargs = {}
        if args.policy in LEARNT:
            from bpp_sim.packing.env import container_spec
            grid = container_spec(sequences[0], values['resolution']).size[:2]
            kwargs, _ = learnt_kwargs(args.policy, args.checkpoint, args.allow_mismatch, grid,
                                      values)
        elif args.checkpoint or args.allow_mismatch:
            raise ValueError(f'--checkpoint and --allow-mismatch are for --policy dqn or ppo, '
                             f'not {args.policy}')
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
    utilizations = []
    for path, seq, target in zip(inputs, sequences, targets):
        try:
            record = pack_sequence(seq, policy, args.env, config, seed=args.seed)
        except ValueError as exc:
            raise CommandError(f'{path}: {exc}') from None
        record['sequence'] = str(path)
        if kwargs.get('checkpoint'):
            record['checkpoint'] = kwargs['checkpoint']
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(target, 'w', encoding='utf-8') as f:
            json.dump(record, f, indent=1)
            f.write('\n')
        utilizations.append(record['utilization'])
        n_un = len(record['unplaced'])
        # Every box the physics env lost, by what happened to it.
        lost = ''.join(f', {len(record[k])} {k.replace("_", " ")}'
                       for k in ('toppled', 'fallen', 'arm_failed') if record.get(k))
        touchdowns = len(record.get('physics', {}).get('touchdowns', []))
        lost += f', {touchdowns} let go on an early touch-down' if touchdowns else ''
        print(f'{path} -> {target}: {len(record["placements"])} placed, {n_un} unplaced{lost}, '
              f'utilization {record["utilization"]:.1%}, decision median '
              f'{record["decision_ms"]["median"]:.2f} ms (policy '
              f'{record["policy_ms"]["median"]:.2f} ms)')
    if len(utilizations) > 1:
        mean, spread = summary_text(utilization_summary(utilizations))
        print(f'summary: {len(utilizations)} sequences, utilization % mean +- s.e. {mean}, '
              f'min / median / max {spread}')
    return 0
