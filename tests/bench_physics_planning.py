"""Physics / structured utilization on unseen metric-cut sequences, per candidate generator and
rule, and what each part of the feedback-driven placement adds: the same policy and sequences
in both envs (default placement error: 5 mm, 1 degree yaw, 1 cm release; camera 320x240 at
4 m), the ratio's spread over sequences (min / median / max), and the gap report (why each
physics episode ended before its structured twin).

    source env.sh && python3 tests/bench_physics_planning.py [SEQUENCES] [SEED0]
        [--rows main|ablation|rs125|no-error|ppo|margin|all] [--json OUT]

Rows: `main` = DBL with corners / extreme / grid under com and stack, and the shipped metric
DQN as trained (com, extreme, 2 cm margin); `ablation` = each part taken away on its own from
the defaults (level tolerance, edge snap, sliding release against any side, observed vs
remembered corners) and all of them (the previous behaviour); `rs125` = DBL on RS-125;
`no-error` = DBL with corners / extreme under com and stack without the placement error;
`ppo` = the shipped RS-125 PPO policy (hole prior and bare actor) and DBL, every grid position;
`margin` = PPO, DBL, the metric DQN and DBL over the grid with a 1 cm support margin.
Not a test (no assertions): a measurement for docs/physics.md. No rclpy, no DDS. Sequences
from SEED0 on (default 1,000,000: the evaluation seeds, unseen in training and tuning; the
defaults were chosen on seeds 4,000,000+).
"""

from __future__ import annotations

import argparse
import json
import time

from bpp_sim.physics import bench
from bpp_sim.physics.env import PhysicsOptions
from bpp_sim.physics.placement import PlacementErrorModel

OFF = {'level_tolerance': 0.0, 'snap': 0.0}
NO_SLIDE = PhysicsOptions(slide_any_side=False)
MAIN = (  # (label, dataset, policy, rule, packing, physics options)
    *[(f'{gen} {rule}', 'metric-cut', 'dbl', rule, {'candidates': gen}, None)
      for gen in ('corners', 'extreme', 'grid') for rule in ('com', 'stack')],
    ('dqn as trained', 'metric-cut', 'dqn', 'com',
     {'candidates': 'extreme', 'placement_margin': 0.02}, None),
)
PIECES = (('without the level tolerance', {'level_tolerance': 0.0}, None),
          ('without the edge snap', {'snap': 0.0}, None),
          ('without the sliding release (-x / -y lean only)', {}, NO_SLIDE),
          ('without all three (the previous behaviour)', OFF, NO_SLIDE))
ABLATION = tuple(
    (f'{gen} stack {what}', 'metric-cut', 'dbl', 'stack', {'candidates': gen, **packing}, opts)
    for gen, pieces in (('extreme', PIECES), ('corners', PIECES[1::2]))
    for what, packing, opts in pieces)
ABLATION += (
    ('corners-remembered stack (defaults otherwise)', 'metric-cut', 'dbl', 'stack',
     {'candidates': 'corners-remembered'}, None),
    ('corners-remembered stack, previous behaviour', 'metric-cut', 'dbl', 'stack',
     {'candidates': 'corners-remembered', **OFF}, NO_SLIDE),
)
RS125 = tuple((f'rs125 {rule}', 'rs125', 'dbl', rule, {'candidates': 'corners'}, None)
              for rule in ('com', 'stack'))
# The same placements without the pick chain's error (no offset, no yaw error, the 1 cm
# release kept): what is left between the two envs is the camera and the settling.
EXACT = PhysicsOptions(placement_error=PlacementErrorModel(position_sigma=0.0, yaw_sigma=0.0))
NO_ERROR = tuple((f'{gen} {rule}, no placement error', 'metric-cut', 'dbl', rule,
                  {'candidates': gen}, EXACT)
                 for gen in ('corners', 'extreme') for rule in ('com', 'stack'))
# The shipped RS-125 PPO policy (with its hole prior, and the bare actor), every grid position
# offered, beside DBL with the same candidates; a row's 7th field is the policy's keywords.
GRID_RS125 = {'candidates': 'grid', 'orientations': 'yaw', 'lookahead': 1}
PPO = (('ppo rs125 stack (hole prior 0.5)', 'rs125', 'ppo', 'stack', GRID_RS125, None),
       ('ppo rs125 stack, bare actor', 'rs125', 'ppo', 'stack', GRID_RS125, None,
        {'hole_weight': 0.0}),
       ('dbl rs125 stack, grid', 'rs125', 'dbl', 'stack', GRID_RS125, None))
# The rules with a support margin: every centre of mass 1 cm inside its support (RS-125's
# cells are 8 cm: 0.125 cells), for the placements the learnt policies and the grid take.
MARGIN = (('ppo rs125 stack (hole prior 0.5), support margin 1 cm', 'rs125', 'ppo', 'stack',
           {**GRID_RS125, 'support_margin': 0.125}, None),
          ('dbl rs125 stack, grid, support margin 1 cm', 'rs125', 'dbl', 'stack',
           {**GRID_RS125, 'support_margin': 0.125}, None),
          ('dqn as trained, support margin 1 cm', 'metric-cut', 'dqn', 'com',
           {'candidates': 'extreme', 'placement_margin': 0.02, 'support_margin': 1.0}, None),
          ('grid com, support margin 1 cm', 'metric-cut', 'dbl', 'com',
           {'candidates': 'grid', 'support_margin': 1.0}, None))
ROWS = {'main': MAIN, 'ablation': ABLATION, 'rs125': RS125, 'no-error': NO_ERROR, 'ppo': PPO,
        'margin': MARGIN}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('sequences', type=int, nargs='?', default=20)
    parser.add_argument('seed0', type=int, nargs='?', default=1_000_000)
    parser.add_argument('--rows', choices=[*ROWS, 'all'], default='all')
    parser.add_argument('--json', help='write the rows here (after each row)')
    args = parser.parse_args()
    chosen = [r for name, rows in ROWS.items() if args.rows in (name, 'all') for r in rows]
    seeds = list(range(args.seed0, args.seed0 + args.sequences))
    cache: dict[str, list] = {}
    rows = []
    for label, dataset, policy, rule, packing, opts, *kw in chosen:
        if dataset not in cache:
            cache[dataset] = bench._sequences(dataset, args.sequences, seed0=args.seed0)
        start = time.perf_counter()
        row = bench.compare(dataset, rule, cache[dataset], policy, options=opts,
                            packing=packing, seeds=seeds, **(kw[0] if kw else {}))
        row['label'] = label
        row['wall_s'] = time.perf_counter() - start
        rows.append(row)
        print(f'{label} ({row["wall_s"]:.0f} s)', flush=True)
        bench._print_compare([row])
        if args.json:
            with open(args.json, 'w', encoding='utf-8') as f:
                json.dump(rows, f, indent=1)
    print(f'\nall rows, seeds {seeds[0]}-{seeds[-1]} (struct / phys = mean utilization; '
          'ratio = phys / struct, then its min / median / max over the sequences):')
    for row in rows:
        print(f'  {row["label"]}')
        bench._print_compare([row])
    print('\nwhy physics episodes ended before their structured twins:')
    bench._print_early_ends(rows)


if __name__ == '__main__':
    main()
