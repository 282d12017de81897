"""`bpp bench core`: speed and quality figures of the packing core (printed, not asserted).

1. Cost of one environment step (candidates and masks for both yaw orientations, the
   heightmap and structure update) at 10x10 (RS-125) and 120x80 (metric cuts at 1 cm), per
   stability rule and candidate generator. Target: <= 1 ms median at 10x10, <= 10 ms at 120x80.
2. Decision time of each heuristic (its select() alone) on RS-125 setting 1, grid candidates.
   Target: 10x faster than PCT's own (DBL 15 ms, HM 11 ms median).
3. Utilization of each heuristic on RS-125 setting 1 (stack, yaw, full grid, 150 items, episode
   ends at the first unplaceable item; PCT: DBL 61.4, HM 56.5, random 37.4) and on the AAAI
   sets (RS, CUT-1, CUT-2) without and with z-rotation, under the `stack` rule.
Times are CPU time of the running thread (time.thread_time), not wall time.
"""

from __future__ import annotations

import time

import numpy as np

from bpp_sim.packing import datasets
from bpp_sim.packing.env import PackingConfig, StructuredPacking

# CPU time of this thread: the machines running the bench are shared, and wall time would
# count the time other jobs hold the cores.
_clock = time.thread_time

PCT_SETTING1 = {'dbl': 61.4, 'hm': 56.5, 'random': 37.4}
HEURISTICS = ('random', 'first-fit', 'dbl', 'hm', 'best-fit')


def _policy(name: str, seed: int = 0):
    # bpp_agent sits above bpp_sim; import lazily so bpp_sim never needs it to import.
    from bpp_agent.policy import make_policy
    return make_policy(name, **({'seed': seed} if name == 'random' else {}))


def pct_position_range(obs: dict, info: dict) -> None:
    """PCT's heuristics scan x <= L - l and y <= W - w with (l, w) the *unrotated* box for
    both yaw orientations, so a turned box never goes flush to the far walls when w < l.
    Masking the same positions reproduces their figures (docs/packing.md)."""
    cands = info['candidates']
    length, width = obs['heightmaps'].shape[1:]
    l, w = int(obs['box'][0]), int(obs['box'][1])
    info['action_mask'] &= (cands.x <= length - l) & (cands.y <= width - w)


def _episodes(config: PackingConfig, sequences, policy_name: str, seed: int = 0,
              mask_filter=None) -> dict:
    """Run sequences; per-step env times, per-decision policy times, utilizations.
    mask_filter(obs, info) may narrow info['action_mask'] in place before each decision."""
    env = StructuredPacking(config.for_sequence(sequences[0]))
    policy = _policy(policy_name, seed)
    steps, decisions, utils, placed = [], [], [], []
    for i, seq in enumerate(sequences):
        obs, info = env.reset(options={'sequence': seq})
        policy.reset(seed + i)
        done = False
        while not done:
            if mask_filter is not None:
                mask_filter(obs, info)
            if not info['action_mask'].any():
                env._finish()  # the same end as the env's own: the rest is unplaced
                break
            t0 = _clock()
            action, _ = policy.select(obs, info)
            t1 = _clock()
            obs, _, done, _, info = env.step(action)
            t2 = _clock()
            decisions.append(t1 - t0)
            steps.append(t2 - t1)
        utils.append(env.utilization())
        placed.append(sum(o['status'] == 'placed' for o in env.outcomes.values()))
    ms = np.array(steps) * 1e3
    dec = np.array(decisions) * 1e3
    return {'step_ms_median': float(np.median(ms)), 'step_ms_p95': float(np.percentile(ms, 95)),
            'decision_ms_median': float(np.median(dec)),
            'decision_ms_p95': float(np.percentile(dec, 95)),
            'decisions_per_s': float(len(dec) / dec.sum() * 1e3),
            'utilization': float(np.mean(utils)), 'utilization_sem': float(
                np.std(utils) / np.sqrt(len(utils))),
            'items': float(np.mean(placed)), 'episodes': len(sequences)}


def bench_steps(quick: bool) -> dict:
    print('-- step cost (env.step: candidates + masks for 2 orientations + update), '
          'policy first-fit')
    print(f'{"grid":8s} {"rule":6s} {"candidates":10s} {"median ms":>10s} {"p95 ms":>8s}')
    out = {}
    small = [datasets.rs125(s) for s in range(5 if quick else 40)]
    big = [datasets.metric_cut(s) for s in range(1 if quick else 4)]
    for label, seqs, gens in (('10x10', small, ('corners', 'extreme', 'grid')),
                              ('120x80', big, ('corners', 'extreme', 'grid'))):
        for rule in ('flat', 'com', 'stack'):
            for gen in gens:
                r = _episodes(PackingConfig(stability=rule, candidates=gen), seqs, 'first-fit')
                out[f'{label}/{rule}/{gen}'] = r
                print(f'{label:8s} {rule:6s} {gen:10s} {r["step_ms_median"]:10.3f} '
                      f'{r["step_ms_p95"]:8.3f}')
    return out


def bench_heuristics(quick: bool) -> dict:
    n = 40 if quick else 2000
    print(f'-- RS-125 setting 1 (stack, yaw, grid candidates), {n} sequences of 150')
    print(f'{"policy":10s} {"util %":>7s} {"+-":>5s} {"PCT %":>6s} {"items":>6s} '
          f'{"decision ms":>12s} {"p95":>6s} {"dec/s":>8s} {"step ms":>8s}')
    seqs = [datasets.rs125(100_000 + s) for s in range(n)]
    cfg = PackingConfig(stability='stack', orientations='yaw', candidates='grid')
    out = {}
    for name in HEURISTICS:
        r = _episodes(cfg, seqs, name)
        out[name] = r
        pct = PCT_SETTING1.get(name)
        print(f'{name:10s} {100 * r["utilization"]:7.1f} {100 * r["utilization_sem"]:5.1f} '
              f'{pct if pct else "":>6} {r["items"]:6.1f} {r["decision_ms_median"]:12.3f} '
              f'{r["decision_ms_p95"]:6.3f} {r["decisions_per_s"]:8.0f} '
              f'{r["step_ms_median"]:8.3f}')
    return out


def bench_pct_range(quick: bool) -> dict:
    n = 40 if quick else 500
    print(f'-- RS-125 setting 1 as above, restricted to PCT\'s position range '
          f'(pct_position_range), {n} sequences')
    print(f'{"policy":10s} {"util %":>7s} {"+-":>5s} {"PCT %":>6s} {"items":>6s}')
    seqs = [datasets.rs125(100_000 + s) for s in range(n)]
    cfg = PackingConfig(stability='stack', orientations='yaw', candidates='grid')
    out = {}
    for name in ('random', 'dbl', 'hm'):
        r = _episodes(cfg, seqs, name, mask_filter=pct_position_range)
        out[name] = r
        print(f'{name:10s} {100 * r["utilization"]:7.1f} {100 * r["utilization_sem"]:5.1f} '
              f'{PCT_SETTING1[name]:>6} {r["items"]:6.1f}')
    return out


def bench_aaai(quick: bool) -> dict:
    n = 20 if quick else 300
    print(f'-- AAAI 2021 sets (stack rule, grid candidates), {n} sequences each: '
          f'utilization % without / with z-rotation')
    out = {}
    names = ('aaai-rs', 'cut-1', 'cut-2')
    print(f'{"policy":10s} ' + ' '.join(f'{d:>14s}' for d in names))
    seqs = {d: [datasets.generate(d, 200_000 + s) for s in range(n)] for d in names}
    for name in HEURISTICS:
        cells = []
        for d in names:
            pair = []
            for orient in ('none', 'yaw'):
                cfg = PackingConfig(stability='stack', orientations=orient, candidates='grid')
                r = _episodes(cfg, seqs[d], name)
                out[f'{name}/{d}/{orient}'] = r
                pair.append(100 * r['utilization'])
            cells.append(f'{pair[0]:6.1f} / {pair[1]:5.1f}')
        print(f'{name:10s} ' + ' '.join(f'{c:>14s}' for c in cells))
    return out


def bench_bins(quick: bool) -> dict:
    n = 10 if quick else 100
    print(f'-- multi-container (3 bins on demand, skip what fits nowhere, stack, yaw, '
          f'extreme), {n} RS-125 sequences of 150')
    seqs = [datasets.rs125(300_000 + s) for s in range(n)]
    cfg = PackingConfig(stability='stack', candidates='extreme', n_containers=3,
                        multi_container='on-demand', on_unplaceable='skip')
    out = {}
    print(f'{"policy":14s} {"util %":>7s} {"items":>6s} {"decision ms":>12s}')
    for name in ('bin-first-fit', 'bin-next-fit', 'bin-worst-fit'):
        r = _episodes(cfg, seqs, name)
        out[name] = r
        print(f'{name:14s} {100 * r["utilization"]:7.1f} {r["items"]:6.1f} '
              f'{r["decision_ms_median"]:12.3f}')
    return out


def bench(quick: bool = False) -> dict:
    return {'steps': bench_steps(quick), 'heuristics': bench_heuristics(quick),
            'pct_range': bench_pct_range(quick), 'aaai': bench_aaai(quick),
            'bins': bench_bins(quick)}
