"""`bpp eval`: run many sequences with each policy; a markdown table and a histogram PNG.

Sequences come from seeds `--seed-base .. --seed-base + --sequences - 1` of each dataset (far
from the training seeds; a checkpoint whose training seeds overlap is refused), or from given
files (`--sequence FILE... | DIR`, e.g. a published test set imported with `bpp datasets
import-cdrl`). One bin; the episode ends at the first box that cannot be placed (the
literature's protocol). `--benchmark NAME` sets everything a published setting fixes.
"""

from __future__ import annotations

import argparse

HELP = 'evaluate policies on dataset sequences: markdown table + utilization histogram'

HEURISTICS = ('random', 'first-fit', 'dbl', 'hm', 'best-fit', 'bin-first-fit',
              'bin-next-fit', 'bin-worst-fit')
EVAL_SEED_BASE = 1_000_000

# Published utilization (%) on the same protocol, from ../shared/anchors.md, for the table:
# (who, figure, the rule it was measured under). A row of the table is comparable with one
# only under the same rule (and the benchmark's orientations).
PUBLISHED: dict[str, list[tuple[str, str, str]]] = {
    'rs125': [('PCT heuristics (DBL / MACS / HM / OnlineBPH / LSAH / BR)',
               '61.4 / 57.3 / 56.5 / 53.3 / 53.1 / 51.0', 'stack'),
              ('CDRL, as PCT ran it', '70.9-74.1', 'stack'),
              ('PCT (ICLR 2022)', '76.0 (76.6)', 'stack'), ('GOPT (RA-L 2024)', '76.1', 'stack')],
    'aaai-rs': [('boundary rule / OnlineBPH', '34.9 / 35.4', 'cdrl'),
                ('CDRL, no rotation', '50.5', 'cdrl')],
    'cut-1': [('boundary rule / OnlineBPH', '41.2 / 51.9', 'cdrl'),
              ('CDRL, no rotation', '73.4', 'cdrl')],
    'cut-2': [('boundary rule / OnlineBPH', '40.8 / 49.2', 'cdrl'),
              ('CDRL, no rotation', '66.9', 'cdrl')],
}


# Flags a --benchmark preset may fix, with their defaults when neither sets them.
PRESET_DEFAULTS = {'stability': 'stack', 'orientations': 'yaw', 'candidates': 'corners',
                   'lookahead': 1, 'placement_margin': 0.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from bpp_sim.packing.benchmarks import BENCHMARKS
    from bpp_sim.packing.stability import RULE_NAMES

    d = PRESET_DEFAULTS
    parser.add_argument('--policy', nargs='+', default=['dqn', 'ppo', *HEURISTICS],
                        metavar='NAME',
                        help='policies to compare (default: every learnt policy and every '
                             'heuristic)')
    parser.add_argument('--benchmark', choices=list(BENCHMARKS),
                        help='a published setting: its dataset, rule, orientations, '
                             'candidates, boxes visible; a flag contradicting it is an error '
                             '(docs/packing.md)')
    parser.add_argument('--dataset', nargs='+', metavar='NAME',
                        help='rs125, aaai-rs, cut-1, cut-2, metric-cut (default: the '
                             'benchmark\'s, else rs125)')
    parser.add_argument('--sequence', nargs='+', metavar='FILE',
                        help='evaluate these sequence files (or every .json / .csv in a '
                             'directory) instead of generated ones')
    parser.add_argument('--sequences', type=int, default=2000, metavar='N',
                        help='sequences per dataset (default %(default)s)')
    parser.add_argument('--baseline-sequences', type=int, metavar='N',
                        help='sequences for the heuristics (default: --sequences); the '
                             'first N of the same seeds')
    parser.add_argument('--seed-base', type=int, default=EVAL_SEED_BASE, metavar='S',
                        help='first sequence seed (default %(default)s, never used in training)')
    parser.add_argument('--checkpoint', metavar='FILE',
                        help='DQN checkpoint (default: the shipped one trained for this '
                             'setting)')
    parser.add_argument('--ppo-checkpoint', metavar='FILE',
                        help='position-map PPO checkpoint (default: the shipped one trained '
                             'for this setting)')
    parser.add_argument('--allow-mismatch', action='store_true',
                        help='run checkpoints trained for another rule, orientations or '
                             'candidates (without a checkpoint: the closest shipped one)')
    parser.add_argument('--ppo-hole-weight', type=float, metavar='W',
                        help='PPO score = logit - W * hole volume in cells (default: '
                             'bpp_agent.ppo.policy.HOLE_WEIGHT; 0: the bare actor). Reported '
                             'as "ppo (hole W)" when not the default')
    parser.add_argument('--stability', choices=list(RULE_NAMES),
                        help=f'default {d["stability"]} (pct is another name for stack)')
    parser.add_argument('--orientations', choices=['none', 'yaw', 'all'],
                        help=f'default {d["orientations"]}')
    parser.add_argument('--candidates', help='candidate generator for every policy (default '
                                             f'{d["candidates"]}: the paper)')
    parser.add_argument('--lookahead', type=int, metavar='K',
                        help=f'boxes visible after the current one (default {d["lookahead"]})')
    parser.add_argument('--placement-margin', type=float, metavar='M',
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
    """Worker: pack one chunk (seeds of a dataset, or loaded sequences) with one policy
    (imports inside for spawn)."""
    import torch

    from bpp_agent.policy import make_policy
    from bpp_agent.runner import pack_sequence
    from bpp_sim.packing import datasets
    from bpp_sim.packing.env import PackingConfig

    torch.set_num_threads(1)
    name, kwargs, dataset, items, env_kwargs = job
    policy = make_policy(name, **kwargs)
    config = PackingConfig(**env_kwargs)
    rows = []
    for i, item in enumerate(items):
        if dataset is None:  # (label, Sequence) from files
            label, seq, seed = item[0], item[1], i
        else:
            label, seq, seed = item, datasets.generate(dataset, seed=item), item
        rec = pack_sequence(seq, policy, 'structured', config, seed=seed)
        rows.append({'sequence': label, 'utilization': rec['utilization'],
                     'placed': len(rec['placements']),
                     'decision_ms': rec['decision_ms']['median'],
                     'policy_ms': rec['policy_ms']['median']})
    return rows


def _check_learnt(name: str, checkpoint: str | None, allow_mismatch: bool,
                  grid: tuple[int, ...], values: dict, dataset: str | None,
                  seeds: range | None) -> tuple[dict, str | None]:
    """(kwargs for make_policy, reason to skip) for `dqn` or `ppo`: the checkpoint trained for
    this setting (a given one that is not is an error; no shipped one: skipped, with the
    error's list of what is shipped), and its training seeds not among the evaluation's."""
    from bpp_agent.cli import CommandError
    from bpp_agent.cli.pack import learnt_kwargs
    from bpp_agent.policy import CheckpointError

    try:
        kwargs, soft = learnt_kwargs(name, checkpoint, allow_mismatch, grid, values)
    except CheckpointError as exc:
        if checkpoint:
            raise CommandError(str(exc)) from None
        return {}, str(exc)
    except (FileNotFoundError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    if dataset is not None:
        import importlib
        module = importlib.import_module(f'bpp_agent.{name}.checkpoint')
        _, config, _ = module.load_policy(kwargs['checkpoint'])
        try:
            config.env.check_unseen(dataset, seeds)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
    if soft:
        kwargs['mismatch'] = '; '.join(soft)
    return kwargs, None


def sequence_files(args: list[str]) -> list:
    """The files of --sequence: each file as given, a directory's .json / .csv sorted."""
    from pathlib import Path

    from bpp_agent.cli import CommandError

    files = []
    for arg in args:
        path = Path(arg)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix.lower() in ('.json', '.csv'))
            if not found:
                raise CommandError(f'--sequence {arg}: no .json or .csv files there')
            files += found
        elif path.is_file():
            files.append(path)
        else:
            raise CommandError(f'--sequence {arg}: no such file or directory')
    return files


def _sources(args: argparse.Namespace, bench) -> list[tuple[str, str | None, list]]:
    """(table key, dataset or None, items) per set: generated seeds, or loaded files."""
    from bpp_agent.cli import CommandError
    from bpp_sim.packing import datasets
    from bpp_sim.packing.benchmarks import check_container
    from bpp_sim.packing.env import container_spec
    from bpp_sim.packing.sequence import SequenceError, load

    if args.sequence:
        if args.dataset:
            raise CommandError('give --dataset or --sequence, not both')
        items, grid = [], None
        for path in sequence_files(args.sequence):
            try:
                seq = load(path)
                if bench is not None:
                    check_container(bench.name, seq.container, seq.unit, str(path))
            except (SequenceError, ValueError) as exc:
                raise CommandError(str(exc)) from None
            if grid is None:
                grid, first = container_spec(seq).size, path
            elif container_spec(seq).size != grid:
                raise CommandError(f'{path}: container {list(seq.container)} differs from '
                                   f'{first}\'s; evaluate them in separate runs')
            items.append((str(path), seq))
        key = args.sequence[0] + (f' (+{len(args.sequence) - 1} more)'
                                  if len(args.sequence) > 1 else '')
        return [(key, None, items)]
    names = args.dataset or [bench.dataset if bench is not None else 'rs125']
    bad = [d for d in names if d not in datasets.GENERATORS]
    if bad:
        raise CommandError(f'unknown dataset {", ".join(bad)}; '
                           f'choose from {", ".join(datasets.GENERATORS)}')
    if bench is not None and names != [bench.dataset]:
        raise CommandError(f'--dataset {" ".join(names)} contradicts --benchmark {bench.name}, '
                           f'which sets --dataset {bench.dataset}')
    seeds = range(args.seed_base, args.seed_base + args.sequences)
    return [(d, d, list(seeds)) for d in names]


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
    from bpp_agent.runner import utilization_summary
    from bpp_sim.packing import datasets
    from bpp_sim.packing.benchmarks import apply_benchmark, benchmark
    from bpp_sim.packing.env import container_spec

    unknown = [p for p in args.policy if p not in policy_names()]
    if unknown:
        raise CommandError(f'unknown policy {", ".join(unknown)}; '
                           f'choose from {", ".join(policy_names())}')
    bench = benchmark(args.benchmark) if args.benchmark else None
    try:
        values = apply_benchmark(args.benchmark,
                                 {k: getattr(args, k) for k in PRESET_DEFAULTS},
                                 PRESET_DEFAULTS)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    baseline = args.baseline_sequences or args.sequences
    hole_weight = HOLE_WEIGHT if args.ppo_hole_weight is None else args.ppo_hole_weight
    if not hole_weight >= 0:
        raise CommandError(f'--ppo-hole-weight must be >= 0, got {hole_weight}')
    if min(args.sequences, args.workers, baseline) <= 0:
        raise CommandError('--sequences, --baseline-sequences and --workers must be > 0')
    sources = _sources(args, bench)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = dict(values)
    results, published, commands = _included(args.include)
    # One worker runs in this process (no pool start-up); more fan out over spawned ones.
    pool = (ProcessPoolExecutor(args.workers, mp_context=get_context('spawn'))
            if args.workers > 1 else None)
    with pool or contextlib.nullcontext():
        run_jobs = pool.map if pool is not None else map
        for key, dataset, items in sources:
            results.setdefault(key, {})
            if bench is not None:
                published[key] = [(p.method, p.utilization, p.rule) for p in bench.published]
            elif dataset in PUBLISHED:
                published[key] = PUBLISHED[dataset]
            first = items[0][1] if dataset is None else datasets.generate(dataset, items[0])
            grid = container_spec(first).size
            seeds = range(items[0], items[-1] + 1) if dataset is not None else None
            for name in args.policy:
                kwargs, skip = {}, None
                if name in LEARNT:  # every sequence; heuristics on --baseline-sequences
                    kwargs, skip = _check_learnt(
                        name, args.checkpoint if name == 'dqn' else args.ppo_checkpoint,
                        args.allow_mismatch, grid, values, dataset, seeds)
                elif name == 'random':
                    kwargs = {'seed': 0}
                label = name
                if name == 'ppo':
                    kwargs['hole_weight'] = hole_weight
                    if hole_weight != HOLE_WEIGHT:
                        label = f'ppo (hole {hole_weight:g})'
                if skip:
                    results[key][label] = {'skipped': skip}
                    print(f'{key:10s} {label:14s} skipped: {skip}')
                    continue
                mismatch = kwargs.pop('mismatch', None)
                start = time.perf_counter()
                todo = items if name in LEARNT else items[:baseline]
                chunks = [todo[i::args.workers] for i in range(args.workers)]
                jobs = [(name, kwargs, dataset, c, env_kwargs) for c in chunks if c]
                rows = [r for part in run_jobs(_pack_chunk, jobs) for r in part]
                util = np.array([r['utilization'] for r in rows])
                summary = utilization_summary(util)
                results[key][label] = {
                    'sequences': len(rows), 'utilization_mean': summary['mean'],
                    'utilization_std': summary['std'], 'utilization_sem': summary['sem'],
                    'utilization_min': summary['min'],
                    'utilization_median': summary['median'],
                    'utilization_max': summary['max'],
                    'placed_mean': float(np.mean([r['placed'] for r in rows])),
                    'decision_ms_median': float(np.median([r['decision_ms'] for r in rows])),
                    'policy_ms_median': float(np.median([r['policy_ms'] for r in rows])),
                    'stability': values['stability'],
                    'orientations': values['orientations'],
                    'candidates': values['candidates'],
                    'checkpoint': kwargs.get('checkpoint'), 'mismatch': mismatch,
                    'utilization': util.tolist(), 'wall_s': time.perf_counter() - start}
                print(f'{key:10s} {label:14s} {100 * util.mean():5.2f}% '
                      f'+- {100 * summary["sem"]:4.2f} s.e.  ({len(rows)} seq, '
                      f'{time.perf_counter() - start:.0f} s)', flush=True)
    command = _command(args, values, sources, baseline, hole_weight)
    (out / 'eval.json').write_text(json.dumps({'command': command, 'results': results,
                                               'published': published}, indent=1),
                                   encoding='utf-8')
    (out / 'eval.md').write_text(markdown_table(results, [*commands, command], published),
                                 encoding='utf-8')
    histogram(results, out / 'eval.png')
    print(f'wrote {out}/eval.md, eval.json, eval.png')
    return 0


def _included(folders: list[str]) -> tuple[dict, dict, list[str]]:
    """(results, published figures, commands) of earlier runs' eval.json, for --include."""
    import json
    from pathlib import Path

    from bpp_agent.cli import CommandError

    results: dict[str, dict[str, dict]] = {}
    published: dict[str, list] = {}
    commands = []
    for folder in folders:
        path = Path(folder) / 'eval.json'
        if not path.is_file():
            raise CommandError(f'--include {folder}: no eval.json there')
        earlier = json.loads(path.read_text(encoding='utf-8'))
        commands.append(earlier['command'])
        for dataset, by_policy in earlier['results'].items():
            results.setdefault(dataset, {}).update(by_policy)
        published.update(earlier.get('published', {}))
    return results, published, commands


def _command(args: argparse.Namespace, values: dict, sources: list, baseline: int,
             hole_weight: float) -> str:
    """The bpp eval command line that reproduces this run (every setting spelt out)."""
    parts = [f'--policy {" ".join(args.policy)}']
    if args.benchmark:
        parts.append(f'--benchmark {args.benchmark}')
    if args.sequence:
        parts.append(f'--sequence {" ".join(args.sequence)}')
    else:
        parts += [f'--dataset {" ".join(k for k, _, _ in sources)}',
                  f'--sequences {args.sequences}', f'--baseline-sequences {baseline}',
                  f'--seed-base {args.seed_base}']
    parts += [f'--stability {values["stability"]}', f'--orientations {values["orientations"]}',
              f'--candidates {values["candidates"]}', f'--lookahead {values["lookahead"]}']
    if values['placement_margin']:
        parts.append(f'--placement-margin {values["placement_margin"]:g}')
    if args.checkpoint:
        parts.append(f'--checkpoint {args.checkpoint}')
    if args.ppo_checkpoint:
        parts.append(f'--ppo-checkpoint {args.ppo_checkpoint}')
    if args.allow_mismatch:
        parts.append('--allow-mismatch')
    if 'ppo' in args.policy:
        parts.append(f'--ppo-hole-weight {hole_weight:g}')
    if args.include:
        parts.append(f'--include {" ".join(args.include)}')
    return 'bpp eval ' + ' '.join(parts)


def markdown_table(results: dict, commands: list[str], published: dict | None = None) -> str:
    """One table per dataset: every policy with its rule, the utilization's mean +- standard
    error and min / median / max (the same strings as `bpp pack`'s summary), the decision
    (candidates, masks and policy) and policy-only times; then the published figures with
    the rule each was measured under."""
    from pathlib import Path

    from bpp_agent.runner import summary_text

    published = PUBLISHED if published is None else published
    lines = [line for c in commands for line in (f'`{c}`', '')]
    for dataset, by_policy in results.items():
        lines += [f'**{dataset}**', '', '| policy | rule | utilization % (mean +- s.e.) | std '
                  '| min / median / max | items placed | decision ms (median) | policy ms '
                  '(median) | sequences |', '|---|---|---|---|---|---|---|---|---|']
        ranked = sorted(by_policy.items(),
                        key=lambda kv: -kv[1].get('utilization_mean', -1.0))
        for name, r in ranked:
            if 'skipped' in r:
                lines.append(f'| {name} | | n/a ({r["skipped"]}) | | | | | | |')
                continue
            if 'utilization_sem' in r:
                mean, spread = summary_text({k: r[f'utilization_{k}'] for k in
                                             ('mean', 'sem', 'min', 'median', 'max')})
            else:  # an older eval.json (--include): mean and std only
                mean, spread = f'{100 * r["utilization_mean"]:.2f}', ''
            rule = r.get('stability', '')
            if r.get('checkpoint'):
                name = f'{name} ({Path(r["checkpoint"]).name})'
            if r.get('mismatch'):
                rule = f'{rule} (checkpoint trained otherwise: {r["mismatch"]})'
            policy_ms = r.get('policy_ms_median')
            lines.append(f'| {name} | {rule} | {mean} | {100 * r["utilization_std"]:.1f} | '
                         f'{spread} | {r["placed_mean"]:.1f} | {r["decision_ms_median"]:.2f} | '
                         f'{"" if policy_ms is None else f"{policy_ms:.2f}"} | '
                         f'{r["sequences"]} |')
        for label, value, rule in published.get(dataset, []):
            lines.append(f'| *published: {label}* | {rule} | {value} | | | | | | |')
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
