"""`bpp eval`: run many sequences with each policy; a markdown table and a histogram PNG.

Sequences come from seeds `--seed-base .. --seed-base + --sequences - 1` of each dataset (far
from the training seeds; a checkpoint whose training seeds overlap is refused), or from given
files (`--sequence FILE... | DIR`, e.g. a published test set imported with `bpp datasets
import-cdrl`). One bin; the episode ends at the first box that cannot be placed (the
literature's protocol). `--benchmark NAME` sets everything a published setting fixes.

`--containers N --multi-container MODE` evaluates a stream instead (docs/packing.md,
"Multi-container evaluation"): each sequence is a stream of `--stream-length` boxes (the
dataset's sequence of that seed, generated longer, so its first 150 boxes are the one-bin
sequence of the seed), N containers are open as MODE says, and when a box fits in no open
container the fullest is closed and an empty one takes its place. The table gives the mean
utilization of the closed containers and the containers used.
"""

from __future__ import annotations

import argparse

HELP = 'evaluate policies on dataset sequences: markdown table + utilization histogram'

HEURISTICS = ('random', 'first-fit', 'dbl', 'hm', 'best-fit', 'bin-first-fit',
              'bin-next-fit', 'bin-worst-fit')
EVAL_SEED_BASE = 1_000_000
STREAM_LENGTH = 300  # RS-125 boxes: about 11 containers' worth at 70 %
STREAM_DATASETS = ('rs125', 'aaai-rs')  # generators that take a length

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
                             'bpp_agent.ppo.policy.HOLE_WEIGHT for a position-map checkpoint, '
                             '0 for a candidate-set one; 0: the bare actor). Reported as '
                             '"ppo (hole W)" when given and not HOLE_WEIGHT')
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
    parser.add_argument('--support-margin', type=float, default=0.0, metavar='CELLS',
                        help='com and stack: every centre of mass at least this far (cells) '
                             'inside its support (default 0: the rules as published)')
    parser.add_argument('--robot-packable', action='store_true',
                        help='offer every policy only the placements the cell\'s UR10 reaches '
                             'without a collision (metric sequences in the cell\'s layout; '
                             'the agent node\'s mask, on the env\'s heightmap)')
    parser.add_argument('--containers', type=int, metavar='N',
                        help='open containers in the stream protocol (with --multi-container)')
    parser.add_argument('--multi-container', metavar='MODE',
                        help='off (N = 1), parallel, sequential or on-demand (N >= 2): '
                             'evaluate streams, closing the fullest container when a box fits '
                             'in no open one; the table gives the closed containers\' '
                             'utilization and the containers used')
    parser.add_argument('--stream-length', type=int, metavar='L',
                        help=f'boxes per stream (default {STREAM_LENGTH}; '
                             f'{", ".join(STREAM_DATASETS)} only; --sequence files are packed '
                             'as they are)')
    parser.add_argument('--ppo-container-score', metavar='HOW',
                        help='several containers: compare PPO candidates across containers by '
                             'log-softmax (default: the log-probability within each '
                             'container) or logit')
    parser.add_argument('--workers', type=int, default=1,
                        help='processes (sequences are split between them)')
    parser.add_argument('--ray', nargs='?', const='local', metavar='ADDRESS',
                        help='shard the sequences over Ray tasks: a Ray of this machine '
                             '(loopback only) without ADDRESS, else a running cluster '
                             '(auto, or HOST:PORT of `ray start --head`); same records and '
                             'table as without it (--workers is then ignored)')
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
    name, kwargs, dataset, items, env_kwargs, generate_kwargs = job
    policy = make_policy(name, **kwargs)
    config = PackingConfig(**env_kwargs)
    rows = []
    for position, item in items:
        if dataset is None:  # (label, Sequence) from files
            # The file's place in the whole list, so the seed does not depend on --workers.
            label, seq, seed = item[0], item[1], position
        else:
            label, seq, seed = item, datasets.generate(dataset, seed=item,
                                                       **generate_kwargs), item
        rec = pack_sequence(seq, policy, 'structured', config, seed=seed)
        row = {'sequence': label, 'utilization': rec['utilization'],
               'placed': len(rec['placements']), 'unplaced': len(rec['unplaced']),
               'decision_ms': rec['decision_ms']['median'],
               'policy_ms': rec['policy_ms']['median']}
        if 'closed_containers' in rec:
            row.update(closed=[c['utilization'] for c in rec['closed_containers']],
                       closed_boxes=[c['boxes'] for c in rec['closed_containers']],
                       open=[c['utilization'] for c in rec['open_containers']],
                       containers_used=rec['containers_used'], boxes=len(seq.boxes))
        rows.append(row)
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


def stream_settings(args: argparse.Namespace, bench) -> dict | None:
    """None for the one-bin protocol; else {'containers', 'mode', 'stream_length'} of the
    stream protocol (CommandError naming the flag for a bad combination)."""
    from bpp_agent.cli import CommandError
    from bpp_sim.packing.env import MULTI_MODES

    n, mode, length = args.containers, args.multi_container, args.stream_length
    if n is None and mode is None:
        if length is not None:
            raise CommandError('--stream-length is for the stream protocol: give '
                               '--containers N --multi-container MODE')
        if args.ppo_container_score is not None:
            raise CommandError('--ppo-container-score is for several containers')
        return None
    if mode is None:
        raise CommandError(f'--containers {n} needs --multi-container MODE: '
                           f'{", ".join(MULTI_MODES)}')
    if mode not in MULTI_MODES:
        raise CommandError(f'unknown --multi-container {mode}; choose from '
                           f'{", ".join(MULTI_MODES)}')
    if n is None:
        if mode != 'off':
            raise CommandError(f'--multi-container {mode} needs --containers N (N >= 2)')
        n = 1
    if n < 1:
        raise CommandError(f'--containers must be >= 1, got {n}')
    if mode == 'off' and n != 1:
        raise CommandError(f'--multi-container off keeps one container open; --containers {n} '
                           'needs parallel, sequential or on-demand')
    if mode != 'off' and n < 2:
        raise CommandError(f'--multi-container {mode} needs --containers >= 2, got {n} '
                           '(one container: --multi-container off)')
    if bench is not None:
        raise CommandError(f'--multi-container contradicts --benchmark {bench.name}, which '
                           'packs one bin and ends at the first box that fits nowhere')
    if args.sequence:
        if length is not None:
            raise CommandError('--stream-length is for generated streams; --sequence files '
                               'are packed as they are')
    else:
        bad = [d for d in (args.dataset or ['rs125']) if d not in STREAM_DATASETS]
        if bad:
            raise CommandError(f'--multi-container: --dataset {", ".join(bad)} makes sequences '
                               f'of a fixed length; streams need {" or ".join(STREAM_DATASETS)}'
                               ' (or --sequence files)')
        length = STREAM_LENGTH if length is None else length
        if length < 1:
            raise CommandError(f'--stream-length must be >= 1, got {length}')
    return {'containers': n, 'mode': mode, 'stream_length': length}


def _stream_key(key: str, stream: dict) -> str:
    """The table key of a stream run: the set, the stream length, containers and mode."""
    length = f', streams of {stream["stream_length"]} boxes' if stream['stream_length'] else ''
    return f'{key}{length}, {stream["containers"]} open ({stream["mode"]})'


def stream_summary(rows: list[dict]) -> dict:
    """The stream protocol's figures over sequences: per sequence the mean utilization of its
    closed containers (summarised as utilization_*), the first closed container's, the
    containers used, closed containers per 1,000 parcels packed into closed containers."""
    import numpy as np

    from bpp_agent.runner import utilization_summary

    with_closed = [r for r in rows if r['closed']]
    if not with_closed:
        raise ValueError('no container was closed in any sequence: the streams are too short '
                         '(--stream-length)')
    means = [float(np.mean(r['closed'])) for r in with_closed]
    summary = utilization_summary(means)
    closed = sum(len(r['closed']) for r in rows)
    parcels = sum(sum(r['closed_boxes']) for r in rows)
    used = np.array([r['containers_used'] for r in rows])
    return {
        'utilization_mean': summary['mean'], 'utilization_sem': summary['sem'],
        'utilization_std': summary['std'], 'utilization_min': summary['min'],
        'utilization_median': summary['median'], 'utilization_max': summary['max'],
        'utilization': means,
        'first_closed_mean': float(np.mean([r['closed'][0] for r in with_closed])),
        'closed_pooled_mean': float(np.mean([u for r in rows for u in r['closed']])),
        'closed_per_sequence': closed / len(rows),
        'containers_used_mean': float(used.mean()), 'containers_used_min': int(used.min()),
        'containers_used_max': int(used.max()),
        'per_1000_parcels': 1000.0 * closed / parcels,
        'without_closed': len(rows) - len(with_closed),
        'unplaced_mean': float(np.mean([r['unplaced'] for r in rows])),
        'per_sequence': [{'sequence': r['sequence'], 'containers_used': r['containers_used'],
                          'closed': r['closed'], 'open': r['open']} for r in rows]}


def run(args: argparse.Namespace) -> int:
    import json
    import time
    from pathlib import Path

    import numpy as np

    from bpp_agent.cli import CommandError
    from bpp_agent.policy import LEARNT, policy_names
    from bpp_agent.ppo.policy import CONTAINER_SCORES, HOLE_WEIGHT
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
    # None: each checkpoint's default (HOLE_WEIGHT, 0 for a candidate-set actor).
    hole_weight = args.ppo_hole_weight
    if hole_weight is not None and not hole_weight >= 0:
        raise CommandError(f'--ppo-hole-weight must be >= 0, got {hole_weight}')
    if min(args.sequences, args.workers, baseline) <= 0:
        raise CommandError('--sequences, --baseline-sequences and --workers must be > 0')
    stream = stream_settings(args, bench)
    container_score = args.ppo_container_score or CONTAINER_SCORES[0]
    if container_score not in CONTAINER_SCORES:
        raise CommandError(f'unknown --ppo-container-score {container_score}; choose from '
                           f'{", ".join(CONTAINER_SCORES)}')
    sources = _sources(args, bench)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = dict(values, support_margin=args.support_margin,
                      robot_packable=args.robot_packable or None)
    generate_kwargs = {}
    if stream is not None:
        env_kwargs.update(n_containers=stream['containers'], multi_container=stream['mode'],
                          on_unplaceable='close')
        if stream['stream_length']:
            generate_kwargs['n'] = stream['stream_length']
    results, published, commands = _included(args.include)
    pool, run_jobs, chunk_count = _executor(args)
    with pool:
        for key, dataset, items in sources:
            if stream is not None:
                key = _stream_key(key, stream)
            results.setdefault(key, {})
            if bench is not None:
                published[key] = [(p.method, p.utilization, p.rule) for p in bench.published]
            elif dataset in PUBLISHED and stream is None:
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
                    if hole_weight is not None and hole_weight != HOLE_WEIGHT:
                        label = f'ppo (hole {hole_weight:g})'
                    if stream is not None:
                        kwargs['container_score'] = container_score
                        if container_score != CONTAINER_SCORES[0]:
                            label = f'{label} ({container_score})'
                if skip:
                    results[key][label] = {'skipped': skip}
                    print(f'{key:10s} {label:14s} skipped: {skip}')
                    continue
                mismatch = kwargs.pop('mismatch', None)
                start = time.perf_counter()
                todo = list(enumerate(items if name in LEARNT else items[:baseline]))
                n_chunks = chunk_count(len(todo))
                chunks = [todo[i::n_chunks] for i in range(n_chunks)]
                jobs = [(name, kwargs, dataset, c, env_kwargs, generate_kwargs)
                        for c in chunks if c]
                parts = list(run_jobs(_pack_chunk, jobs))
                # Back into sequence order, so every figure is the same whatever --workers.
                rows = [None] * len(todo)
                for i, part in enumerate(parts):
                    rows[i::n_chunks] = part
                if stream is not None:
                    try:
                        figures = stream_summary(rows)
                    except ValueError as exc:
                        raise CommandError(f'{key}: {exc}') from None
                    results[key][label] = {
                        'protocol': 'stream', 'sequences': len(rows), **figures,
                        'containers': stream['containers'], 'multi_container': stream['mode'],
                        'stream_length': stream['stream_length'],
                        'placed_mean': float(np.mean([r['placed'] for r in rows])),
                        'decision_ms_median': float(np.median([r['decision_ms']
                                                               for r in rows])),
                        'policy_ms_median': float(np.median([r['policy_ms'] for r in rows])),
                        'stability': values['stability'],
                        'support_margin': args.support_margin,
                        'robot_packable': args.robot_packable,
                        'orientations': values['orientations'],
                        'candidates': values['candidates'],
                        'checkpoint': kwargs.get('checkpoint'), 'mismatch': mismatch,
                        'wall_s': time.perf_counter() - start}
                    print(f'{key}: {label:14s} closed containers '
                          f'{100 * figures["utilization_mean"]:5.2f}% '
                          f'+- {100 * figures["utilization_sem"]:4.2f} s.e., '
                          f'{figures["containers_used_mean"]:.2f} containers per sequence, '
                          f'{figures["per_1000_parcels"]:.1f} per 1,000 parcels '
                          f'({len(rows)} seq, {time.perf_counter() - start:.0f} s)', flush=True)
                    continue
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
                    'support_margin': args.support_margin,
                    'robot_packable': args.robot_packable,
                    'orientations': values['orientations'],
                    'candidates': values['candidates'],
                    'checkpoint': kwargs.get('checkpoint'), 'mismatch': mismatch,
                    'utilization': util.tolist(), 'wall_s': time.perf_counter() - start}
                print(f'{key:10s} {label:14s} {100 * util.mean():5.2f}% '
                      f'+- {100 * summary["sem"]:4.2f} s.e.  ({len(rows)} seq, '
                      f'{time.perf_counter() - start:.0f} s)', flush=True)
    command = _command(args, values, sources, baseline, hole_weight, stream, container_score)
    (out / 'eval.json').write_text(json.dumps({'command': command, 'results': results,
                                               'published': published}, indent=1),
                                   encoding='utf-8')
    (out / 'eval.md').write_text(markdown_table(results, [*commands, command], published),
                                 encoding='utf-8')
    histogram(results, out / 'eval.png')
    print(f'wrote {out}/eval.md, eval.json, eval.png')
    return 0


def _executor(args: argparse.Namespace):
    """(context, map(fn, jobs), chunks for n sequences). One worker runs in this process (no
    pool start-up); more fan out over spawned ones, or over Ray tasks with --ray
    (bpp_agent.ray_eval: the same jobs and function, so the same records)."""
    import contextlib
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    if args.ray is not None:
        from bpp_agent import ray_eval
        from bpp_agent.ray_cluster import ray_session
        return ray_session(args.ray), _ray_jobs(ray_eval), ray_eval.shard_count
    if args.workers > 1:
        pool = ProcessPoolExecutor(args.workers, mp_context=get_context('spawn'))
        return pool, pool.map, lambda n: args.workers
    return contextlib.nullcontext(), map, lambda n: 1


def _ray_jobs(ray_eval):
    """map(fn, jobs) over Ray tasks; a sequence that fails every retry is a CommandError
    naming it."""
    from bpp_agent.cli import CommandError

    def run_jobs(fn, jobs):
        try:
            return ray_eval.run_shards(fn, list(jobs))
        except ray_eval.ShardFailure as exc:
            raise CommandError(str(exc)) from None
    return run_jobs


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
             hole_weight: float | None, stream: dict | None = None,
             container_score: str = 'log-softmax') -> str:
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
    if args.support_margin:
        parts.append(f'--support-margin {args.support_margin:g}')
    if args.robot_packable:
        parts.append('--robot-packable')
    if stream is not None:
        parts += [f'--containers {stream["containers"]}',
                  f'--multi-container {stream["mode"]}']
        if stream['stream_length']:
            parts.append(f'--stream-length {stream["stream_length"]}')
        if 'ppo' in args.policy:
            parts.append(f'--ppo-container-score {container_score}')
    if args.checkpoint:
        parts.append(f'--checkpoint {args.checkpoint}')
    if args.ppo_checkpoint:
        parts.append(f'--ppo-checkpoint {args.ppo_checkpoint}')
    if args.allow_mismatch:
        parts.append('--allow-mismatch')
    if 'ppo' in args.policy and hole_weight is not None:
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
        if any(r.get('protocol') == 'stream' for r in by_policy.values()):
            lines += stream_table(dataset, by_policy)
            continue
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


def stream_table(key: str, by_policy: dict) -> list[str]:
    """The stream protocol's table: the closed containers' utilization (mean over sequences of
    each sequence's mean, +- s.e., min / median / max), the first closed container's, the
    containers used per sequence and closed containers per 1,000 parcels."""
    from pathlib import Path

    from bpp_agent.runner import summary_text

    lines = [f'**{key}**', '', '| policy | rule | closed containers: utilization % (mean +- '
             's.e.) | min / median / max | first closed % | containers used per sequence '
             '(min-max) | closed per sequence | per 1,000 parcels | decision ms (median) | '
             'sequences |', '|---|---|---|---|---|---|---|---|---|---|']
    ranked = sorted(by_policy.items(), key=lambda kv: -kv[1].get('utilization_mean', -1.0))
    for name, r in ranked:
        if 'skipped' in r:
            lines.append(f'| {name} | | n/a ({r["skipped"]}) | | | | | | | |')
            continue
        mean, spread = summary_text({k: r[f'utilization_{k}'] for k in
                                     ('mean', 'sem', 'min', 'median', 'max')})
        rule = r.get('stability', '')
        if r.get('checkpoint'):
            name = f'{name} ({Path(r["checkpoint"]).name})'
        if r.get('mismatch'):
            rule = f'{rule} (checkpoint trained otherwise: {r["mismatch"]})'
        lines.append(f'| {name} | {rule} | {mean} | {spread} | '
                     f'{100 * r["first_closed_mean"]:.2f} | {r["containers_used_mean"]:.2f} '
                     f'({r["containers_used_min"]}-{r["containers_used_max"]}) | '
                     f'{r["closed_per_sequence"]:.2f} | {r["per_1000_parcels"]:.1f} | '
                     f'{r["decision_ms_median"]:.2f} | {r["sequences"]} |')
    lines.append('')
    return lines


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
