"""How far one box a cell out of place moves a whole episode, with no physics at all: the
structured environment against itself. Each sequence is packed once as it is, then again with
one box grown by one cell along x or y (the box chosen at random among the first half of the
sequence, the axis at random; --boxes: that many at once): the footprint a box takes in the
observed heightmap when it lands a few millimetres over a grid line, which is what the physics
environment's placement error does to the map. Prints, per sequence, the perturbed runs'
utilization over the unperturbed one (the grown box counted at its own volume), and over all
of them the ratio's min / median / max and the share below 0.92 (the per-sequence floor
`bpp bench physics` reports against).

    source env.sh && python3 tests/bench_cascade.py [--sequences 20] [--runs 5] [--boxes 1]
        [--candidates extreme] [--rule com]

Not a test (no assertions): a measurement. The sequences are `bpp bench physics`'s (metric cuts
from seed 1,000,000); the perturbations' random generator is seeded by --seed.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from bpp_agent.policy import make_policy
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.sequence import Sequence
from bpp_sim.physics.bench import _sequences, EVAL_SEED0, PER_SEQUENCE_TARGET


def pack(seq: Sequence, cfg: PackingConfig, policy_name: str) -> StructuredPacking:
    env = StructuredPacking(cfg)
    policy = make_policy(policy_name)
    obs, info = env.reset(seed=0, options={'sequence': seq})
    policy.reset(0)
    done = False
    while not done:
        action = policy.select(obs, info)[0] if info['action_mask'].any() else 0
        obs, _, done, _, info = env.step(action)
    return env


def grown(seq: Sequence, picks: list[tuple[int, int]], cell: float) -> Sequence:
    """The sequence with box `index` grown by one cell along `axis` for each pick."""
    boxes = list(seq.boxes)
    for index, axis in picks:
        size = list(boxes[index].size)
        size[axis] += cell
        boxes[index] = replace(boxes[index], size=tuple(size))
    return Sequence(seq.container, boxes, seq.unit, dict(seq.meta))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--sequences', type=int, default=20)
    ap.add_argument('--runs', type=int, default=5, help='perturbed runs per sequence')
    ap.add_argument('--boxes', type=int, default=1, help='boxes grown in each perturbed run')
    ap.add_argument('--candidates', default='extreme')
    ap.add_argument('--rule', default='com')
    ap.add_argument('--policy', default='dbl')
    ap.add_argument('--seed', type=int, default=0, help='seed of the perturbations')
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    seqs = _sequences('metric-cut', args.sequences, seed0=EVAL_SEED0)
    ratios, per_seq = [], []
    for s, seq in enumerate(seqs):
        cfg = PackingConfig(stability=args.rule, candidates=args.candidates).for_sequence(seq)
        cell = float(cfg.resolution)
        base = pack(seq, cfg, args.policy).utilization()
        volume = float(np.prod(seq.container))
        mine = []
        for _ in range(args.runs):
            half = max(1, len(seq.boxes) // 2)
            indices = rng.choice(half, size=min(args.boxes, half), replace=False)
            picks = [(int(i), int(rng.integers(0, 2))) for i in indices]
            env = pack(grown(seq, picks, cell), cfg, args.policy)
            u = env.utilization()
            for index, axis in picks:
                if env.outcomes.get(index, {}).get('status') == 'placed':
                    # A grown box counts at its own volume.
                    size = seq.boxes[index].size
                    u -= cell * size[1 - axis] * size[2] / volume
            mine.append(u / base)
        ratios += mine
        per_seq.append(min(mine))
        print(f'seed {EVAL_SEED0 + s}: unperturbed {base:.3f}; perturbed / unperturbed '
              + ' '.join(f'{r:.3f}' for r in mine), flush=True)
    r = np.array(ratios)
    print(f'{args.policy}, {args.rule}, {args.candidates}: {len(seqs)} sequences x {args.runs} '
          f'runs, {args.boxes} box(es) grown by one cell in each')
    print(f'ratio over all runs: min {r.min():.3f} / median {np.median(r):.3f} / max '
          f'{r.max():.3f}; mean {r.mean():.3f}; below {PER_SEQUENCE_TARGET}: '
          f'{int((r < PER_SEQUENCE_TARGET).sum())} of {len(r)} runs')
    print(f'sequences with at least one run below {PER_SEQUENCE_TARGET}: '
          f'{int((np.array(per_seq) < PER_SEQUENCE_TARGET).sum())} of {len(seqs)}')


if __name__ == '__main__':
    main()
