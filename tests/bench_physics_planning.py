"""Physics / structured utilization on the metric-cut parcels by planning: the same policy and
sequences in both envs (default placement error: 5 mm, 1 degree yaw, 1 cm release), with the
boxes planned exact-fit (margin 0) or with the agent node's clearance (each box planned
`placement_margin` longer and wider, released centred in that footprint, leaning to its -x/-y
neighbour). The question: does the clearance the cell runs with cost real (settled) volume, or
only planned volume?

    source env.sh && python3 tests/bench_physics_planning.py [SEQUENCES] [SEED0] [--json OUT]

Not a test (no assertions): a measurement for docs/physics.md. No rclpy, no DDS. Sequences
from SEED0 on (default 100: not the bench's 0-5, not the DQN's training seeds).
"""

from __future__ import annotations

import argparse
import json
import time

from bpp_sim.physics import bench

CELL = {'candidates': 'extreme', 'orientations': 'yaw', 'lookahead': 1}   # the agent node's
ROWS = (  # (policy, rule, packing overrides)
    ('dbl', 'stack', {'candidates': 'corners'}),            # `bpp bench physics`'s planning
    *[('dbl', rule, dict(CELL)) for rule in ('flat', 'com', 'stack', 'support-ratio', 'none')],
    ('dbl', 'com', dict(CELL, placement_margin=0.01)),
    ('dbl', 'com', dict(CELL, placement_margin=0.02)),
    ('dqn', 'com', dict(CELL, placement_margin=0.02)),   # as trained and as the cell runs it
    ('dqn', 'stack', dict(CELL, placement_margin=0.02)),
    ('dqn', 'com', dict(CELL)),                          # off its training distribution
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('sequences', type=int, nargs='?', default=20)
    parser.add_argument('seed0', type=int, nargs='?', default=100)
    parser.add_argument('--json', help='write the rows here')
    args = parser.parse_args()
    seqs = bench._sequences('metric-cut', args.sequences, seed0=args.seed0)
    rows = []
    for policy, rule, packing in ROWS:
        start = time.perf_counter()
        row = bench.compare('metric-cut', rule, seqs, policy, packing=packing)
        row['wall_s'] = time.perf_counter() - start
        rows.append(row)
        print(f'{policy} {rule} {packing} ({row["wall_s"]:.0f} s)', flush=True)
        bench._print_compare([row])
    print('\nall rows (struct / phys = mean utilization; ratio = phys / struct):')
    bench._print_compare(rows)
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(rows, f, indent=1)


if __name__ == '__main__':
    main()
