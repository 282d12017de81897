"""`bpp eval`: run many sequences with each policy; a markdown table and a histogram PNG.

Sequences come from seeds `--seed-base .. --seed-base + --sequences - 1` of each dataset (far
from the training seeds; a DQN checkpoint whose training seeds overlap is refused). One bin;
the episode ends at the first box that cannot be placed (the literature's protocol).
"""

from __future__ import annotations

import argparse

HELP = 'evaluate policies on dataset sequences: markdown table + utilization histogram'

HEURISTICS = ('random', 'first-fit', 'dbl', 'hm', 'best-fit', 'bin-first-fit',
              'bin-next-fit', 'bin-worst-fit')
EVAL_SEED_BASE = 1_000_000

# Published utilization (%) on the same protocol, from ../shared/anchors.md, for the table.
PUBLISHED: dict[str, list[tuple[str, str]]] = {
    'rs125': [('PCT heuristics (DBL / MACS / HM / OnlineBPH / LSAH / BR)',
               '61.4 / 57.3 / 56.5 / 53.3 / 53.1 / 51.0'),
              ('CDRL (AAAI 2021)', '70.9-74.1'), ('PCT (ICLR 2022)', '76.0 (76.6)'),
              ('GOPT (RA-L 2024)', '76.1')],
    'aaai-rs': [('boundary rule / OnlineBPH', '34.9 / 35.4'), ('CDRL, no rotation', '50.5')],
    'cut-1': [('boundary rule / OnlineBPH', '41.2 / 51.9'), ('CDRL, no rotation', '73.4')],
    'cut-2': [('boundary rule / OnlineBPH', '40.8 / 49.2'), ('CDRL, no rotation', '66.9')],
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--policy', nargs='+', default=['dqn', *HEURISTICS], metavar='NAME',
                        help='policies to compare (default: dqn and every heuristic)')
    parser.add_argument('--dataset', nargs='+', default=['rs125'], metavar='NAME',
                        help='rs125, aaai-rs, cut-1, cut-2, metric-cut')
    parser.add_argument('--sequences', type=int, default=2000, metavar='N',
                        help='sequences per dataset (default %(default)s)')
    parser.add_argument('--baseline-sequences', type=int, metavar='N',
                        help='sequences for the heuristics (default: --sequences); the '
                             'first N of the same seeds')
    parser.add_argument('--seed-base', type=int, default=EVAL_SEED_BASE, metavar='S',
                        help='first sequence seed (default %(default)s, never used in training)')
    parser.add_argument('--checkpoint', metavar='FILE',
                        help='DQN checkpoint (default: the shipped one)')
    parser.add_argument('--ppo-checkpoint', metavar='FILE',
                        help='position-map PPO checkpoint (default: the shipped one)')
    parser.add_argument('--ppo-hole-weight', type=float, metavar='W',
                        help='PPO score = logit - W * hole volume in cells (default: '
                             'bpp_agent.ppo.policy.HOLE_WEIGHT; 0: the bare actor). Reported '
                             'as "ppo (hole W)" when not the default')
    parser.add_argument('--stability', default='stack')
    parser.add_argument('--orientations', default='yaw', choices=['none', 'yaw', 'all'])
    parser.add_argument('--candidates', default='corners',
                        help='candidate generator for every policy (corners: the paper)')
    parser.add_argument('--lookahead', type=int, default=1, metavar='K')
    parser.add_argument('--placement-margin', type=float, default=0.0, metavar='M',
                        help='metres added to a metric box\'s length and width before rounding '
                             'up to cells (the agent node\'s placement_margin; default 0)')
    parser.add_argument('--workers', type=int, default=1,
                        help='processes (sequences are split between them)')
    parser.add_argument('--include', nargs='+', default=[], metavar='DIR',
                        help='merge the results of earlier `bpp eval` runs (their eval.json) '
                             'into this table; policies run here replace theirs')
    parser.add_argument('--out', required=True, metavar='DIR',
                        help='writes eval.md, eval.json, eval.png')


def _pack_chunk(job: tuple) -> list[dict]:
    """Worker: pack the seeds of one chunk with one policy (imports inside for spawn)."""
    import torch

    from bpp_agent.policy import make_policy
    from bpp_agent.runner import pack_sequence
    from bpp_sim.packing import datasets
    from bpp_sim.packing.env import PackingConfig

    torch.set_num_threads(1)
    name, kwargs, dataset, seeds, env_kwargs = job
    policy = make_policy(name, **kwargs)
    config = PackingConfig(**env_kwargs)
    rows = []
    for seed in seeds:
        rec = pack_sequence(datasets.generate(dataset, seed=seed), policy, 'structured',
                            config, seed=seed)
        rows.append({'seed': seed, 'utilization': rec['utilization'],
                     'placed': len(rec['placements']),
                     'decision_ms': rec['decision_ms']['median']})
    return rows


def _check_learnt(name: str, checkpoint: str | None, seeds: range,
                  dataset: str) -> tuple[dict, str | None]:
    """(kwargs for make_policy, reason to skip) for `dqn` or `ppo` after checking the
    checkpoint's grid and that its training seeds do not overlap the evaluation's."""
    from bpp_agent.cli import CommandError
    from bpp_agent.dqn import checkpoint as dqn_checkpoint
    from bpp_agent.policy import learnt_checkpoint
    from bpp_agent.ppo import checkpoint as ppo_checkpoint
    from bpp_sim.packing import datasets
    from bpp_sim.packing.env import container_spec

    grid = container_spec(datasets.generate(dataset, seed=seeds.start)).size
    try:
        path = learnt_checkpoint(name, checkpoint, grid)
    except FileNotFoundError as exc:
        return {}, str(exc)
    load = dqn_checkpoint.load_policy if name == 'dqn' else ppo_checkpoint.load_policy
    try:
        _, config, _ = load(path)
    except (FileNotFoundError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    problem = dqn_checkpoint.grid_mismatch(path, config, grid)
    if problem:
        return {}, problem
    try:
        config.env.check_unseen(dataset, seeds)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    return {'checkpoint': path}, None


def run(args: argparse.Namespace) -> int:
    import contextlib
    import json
    import time
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context
    from pathlib import Path

    import numpy as np

    from bpp_agent.cli import CommandError
    from bpp_agent.policy import LEARNT, policy_names
    from bpp_agent.ppo.policy import HOLE_WEIGHT
    from bpp_sim.packing import datasets

    unknown = [p for p in args.policy if p not in policy_names()]
    if unknown:
        raise CommandError(f'unknown policy {", ".join(unknown)}; '
                           f'choose from {", ".join(policy_names())}')
    bad = [d for d in args.dataset if d not in datasets.GENERATORS]
    if bad:
        raise CommandError(f'unknown dataset {", ".join(bad)}; '
                           f'choose from {", ".join(datasets.GENERATORS)}')
    baseline = args.baseline_sequences or args.sequences
    hole_weight = HOLE_WEIGHT if args.ppo_hole_weight is None else args.ppo_hole_weight
    if not hole_weight >= 0:
        raise CommandError(f'--ppo-hole-weight must be >= 0, got {hole_weight}')
    if min(args.sequences, args.workers, baseline) <= 0:
        raise CommandError('--sequences, --baseline-sequences and --workers must be > 0')
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.seed_base, args.seed_base + args.sequences)
    env_kwargs = {'stability': args.stability, 'orientations': args.orientations,
                  'candidates': args.candidates, 'lookahead': args.lookahead,
                  'placement_margin': args.placement_margin}
    results: dict[str, dict[str, dict]] = {}
    commands = []
    for folder in args.include:
        path = Path(folder) / 'eval.json'
        if not path.is_file():
            raise CommandError(f'--include {folder}: no eval.json there')
        earlier = json.loads(path.read_text(encoding='utf-8'))
        commands.append(earlier['command'])
        for dataset, by_policy in earlier['results'].items():
            results.setdefault(dataset, {}).update(by_policy)
    # One worker runs in this process (no pool start-up); more fan out over spawned ones.
    pool = (ProcessPoolExecutor(args.workers, mp_context=get_context('spawn'))
            if args.workers > 1 else None)
    with pool or contextlib.nullcontext():
        run_jobs = pool.map if pool is not None else map
        for dataset in args.dataset:
            results.setdefault(dataset, {})
            for name in args.policy:
                kwargs, skip = {}, None
                if name in LEARNT:  # every sequence; heuristics on --baseline-sequences
                    kwargs, skip = _check_learnt(
                        name, args.checkpoint if name == 'dqn' else args.ppo_checkpoint,
                        seeds, dataset)
                elif name == 'random':
                    kwargs = {'seed': 0}
                label = name
                if name == 'ppo':
                    kwargs['hole_weight'] = hole_weight
                    if hole_weight != HOLE_WEIGHT:
                        label = f'ppo (hole {hole_weight:g})'
                if skip:
                    results[dataset][label] = {'skipped': skip}
                    print(f'{dataset:10s} {label:14s} skipped: {skip}')
                    continue
                start = time.perf_counter()
                todo = list(seeds) if name in LEARNT else list(seeds)[:baseline]
                chunks = [todo[i::args.workers] for i in range(args.workers)]
                jobs = [(name, kwargs, dataset, c, env_kwargs) for c in chunks if c]
                rows = [r for part in run_jobs(_pack_chunk, jobs) for r in part]
                util = np.array([r['utilization'] for r in rows])
                results[dataset][label] = {
                    'sequences': len(rows), 'utilization_mean': float(util.mean()),
                    'utilization_std': float(util.std()),
                    'placed_mean': float(np.mean([r['placed'] for r in rows])),
                    'decision_ms_median': float(np.median([r['decision_ms'] for r in rows])),
                    'utilization': util.tolist(), 'wall_s': time.perf_counter() - start}
                print(f'{dataset:10s} {label:14s} {100 * util.mean():5.1f}% '
                      f'+- {100 * util.std():4.1f}  ({len(rows)} seq, '
                      f'{time.perf_counter() - start:.0f} s)', flush=True)
    parts = [f'--policy {" ".join(args.policy)}', f'--dataset {" ".join(args.dataset)}',
             f'--sequences {args.sequences}', f'--baseline-sequences {baseline}',
             f'--seed-base {args.seed_base}',
             f'--stability {args.stability}', f'--orientations {args.orientations}',
             f'--candidates {args.candidates}', f'--lookahead {args.lookahead}']
    if args.placement_margin:
        parts.append(f'--placement-margin {args.placement_margin:g}')
    if args.checkpoint:
        parts.append(f'--checkpoint {args.checkpoint}')
    if args.ppo_checkpoint:
        parts.append(f'--ppo-checkpoint {args.ppo_checkpoint}')
    if 'ppo' in args.policy:
        parts.append(f'--ppo-hole-weight {hole_weight:g}')
    if args.include:
        parts.append(f'--include {" ".join(args.include)}')
    command = 'bpp eval ' + ' '.join(parts)
    (out / 'eval.json').write_text(json.dumps({'command': command, 'results': results},
                                              indent=1), encoding='utf-8')
    (out / 'eval.md').write_text(markdown_table(results, [*commands, command]),
                                 encoding='utf-8')
    histogram(results, out / 'eval.png')
    print(f'wrote {out}/eval.md, eval.json, eval.png')
    return 0


def markdown_table(results: dict, commands: list[str]) -> str:
    lines = [line for c in commands for line in (f'`{c}`', '')]
    for dataset, by_policy in results.items():
        lines += [f'**{dataset}**', '', '| policy | utilization % (mean +- std) | items placed '
                  '| decision ms (median) | sequences |', '|---|---|---|---|---|']
        ranked = sorted(by_policy.items(),
                        key=lambda kv: -kv[1].get('utilization_mean', -1.0))
        for name, r in ranked:
            if 'skipped' in r:
                lines.append(f'| {name} | n/a ({r["skipped"]}) | | | |')
                continue
            lines.append(f'| {name} | {100 * r["utilization_mean"]:.1f} +- '
                         f'{100 * r["utilization_std"]:.1f} | {r["placed_mean"]:.1f} | '
                         f'{r["decision_ms_median"]:.2f} | {r["sequences"]} |')
        for label, value in PUBLISHED.get(dataset, []):
            lines.append(f'| *published: {label}* | {value} | | | |')
        lines.append('')
    return '\n'.join(lines)


def histogram(results: dict, path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 1, figsize=(8, 3.2 * len(results)), squeeze=False)
    for ax, (dataset, by_policy) in zip(axes[:, 0], results.items()):
        for name, r in by_policy.items():
            if 'utilization' in r:
                ax.hist(r['utilization'], bins=40, range=(0, 1), histtype='step',
                        label=f'{name} ({100 * r["utilization_mean"]:.1f}%)')
        ax.set_title(dataset)
        ax.set_xlabel('utilization')
        ax.set_ylabel('sequences')
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
