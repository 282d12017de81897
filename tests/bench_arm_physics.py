"""What robot-packability costs in physics: the same policy on the same unseen metric cuts in
the physics env placed as today's `bpp pack --env physics` places (each box released above its
target: no arm, no mask) and placed by the simulated UR10 (`--arm`: links and tool colliding,
the reachability mask, every choice planned in full before it is taken). The agent node's
setting: the cell's 1.2 x 0.8 x 0.8 m container at 1 cm, `com`, yaw, extreme points, 2 cm
placement margin, the reject lane for a box that fits nowhere. Prints per sequence and min /
median / max over them: utilization both ways and the difference, toppled + fallen, the arm's
failures and link contacts, the decision time.

    source env.sh && python3 tests/bench_arm_physics.py [--policy dqn|dbl|ppo] [--seeds A-B]
        [--modes direct,arm,arm-rigid]

Not a test (no assertions): a measurement. No rclpy, no DDS.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bpp_agent.policy import LEARNT, make_policy, resolve_checkpoint
from bpp_agent.runner import make_env, pack_sequence
from bpp_sim.packing import datasets
from bpp_sim.packing.env import PackingConfig

from bench_packable import mmm   # run as tests/bench_arm_physics.py: tests/ is on the path

# A box that fits nowhere (or nowhere the arm reaches) goes to the reject lane and the next
# one comes, as in the cell (`on_unplaceable='skip'`).
SETTING = dict(stability='com', orientations='yaw', candidates='extreme',
               placement_margin=0.02, on_unplaceable='skip')
# How each mode places (PackingConfig.extra).
MODES = {'direct': {}, 'arm': {'physics': {'arm': True}},
         'arm-rigid': {'physics': {'arm': True, 'tracked': False}}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--policy', default='dqn')
    ap.add_argument('--seeds', default='1000000-1000019')
    ap.add_argument('--checkpoint', help='a learnt policy\'s checkpoint (default: the shipped '
                                         'one trained for this setting)')
    ap.add_argument('--modes', default='direct,arm',
                    help='direct and any of: arm (followed as the arm node follows a plan: '
                         'touch-down release, tracking failures), arm-rigid (every plan '
                         'followed to its end)')
    ap.add_argument('--support-margin', type=float, default=0.0, metavar='CELLS',
                    help='com: the centre of mass at least this far inside the support polygon '
                         '(PackingConfig.support_margin; the agent node\'s support_margin)')
    args = ap.parse_args()
    a, _, b = args.seeds.partition('-')
    seeds = list(range(int(a), int(b or a) + 1))
    kwargs = {}
    if args.policy in LEARNT:
        kwargs['checkpoint'] = resolve_checkpoint(args.policy, args.checkpoint, (120, 80),
                                                  rule='com', orientations='yaw',
                                                  candidates='extreme')
    if args.policy == 'ppo':
        kwargs['hole_weight'] = 0.0   # the candidate-set actor bare, as evaluated
    policy = make_policy(args.policy, **kwargs)
    modes = args.modes.split(',')
    unknown = [m for m in modes if m not in MODES]
    if unknown or 'direct' not in modes:
        ap.error(f'--modes: direct and any of {", ".join(MODES)}; got {args.modes}')
    rows = []
    envs = {}
    try:
        for s in seeds:
            seq = datasets.generate('metric-cut', s)
            row = {'seed': s}
            for mode in modes:
                cfg = PackingConfig(**SETTING, support_margin=args.support_margin,
                                    extra=MODES[mode]).for_sequence(seq)
                if mode not in envs:
                    envs[mode] = make_env('physics', cfg)
                start = time.perf_counter()
                rec = pack_sequence(seq, policy, 'physics', cfg, seed=0, env=envs[mode])
                counts, phys = rec['physics']['counts'], rec['physics']
                row[mode] = {
                    'utilization': rec['utilization'],
                    'bad': counts['toppled'] + counts['fallen'],
                    'arm_failed': counts.get('arm_failed', 0),
                    'contacts': sum(len(c['contacts']) for c in phys.get('arm_contacts', [])),
                    'touchdowns': len(phys.get('touchdowns', [])),
                    'stops': len(phys.get('arm_stops', [])),
                    'placed': counts['placed'],
                    'decision_ms': rec['decision_ms']['median'],
                    'wall_s': time.perf_counter() - start}
            rows.append(row)
            parts = []
            for mode in modes:
                m = row[mode]
                arm = '' if mode == 'direct' else (
                    f', {m["arm_failed"]} arm failed, {m["contacts"]} link contacts, '
                    f'{m["touchdowns"]} touch-downs, {m["stops"]} arm stops; decision median '
                    f'{m["decision_ms"]:.1f} ms')
                parts.append(f'{mode} {m["utilization"]:.3f} ({m["placed"]} placed, {m["bad"]} '
                             f'toppled or fallen{arm}, {m["wall_s"]:.0f} s)')
            print(f'{s}: ' + '; '.join(parts), flush=True)
    finally:
        for env in envs.values():
            env.close()
    print(f'policy {args.policy}, {len(rows)} sequences (seeds {seeds[0]}-{seeds[-1]}), physics, '
          f'support margin {args.support_margin} cells')
    du = np.array([r['direct']['utilization'] for r in rows])
    for mode in modes:
        u = np.array([r[mode]['utilization'] for r in rows])
        print(f'utilization, {mode:<10}: {mmm(u)}; mean {u.mean():.4f}')
        if mode != 'direct':
            print(f'{mode} - direct (points): {mmm(100 * (u - du))}; mean '
                  f'{100 * (u - du).mean():+.2f}')
    for mode in modes:
        placed = sum(r[mode]['placed'] + r[mode]['bad'] for r in rows)
        bad = sum(r[mode]['bad'] for r in rows)
        print(f'{mode}: toppled or fallen {bad} of {placed} released; arm failed '
              f'{sum(r[mode]["arm_failed"] for r in rows)}; link contacts '
              f'{sum(r[mode]["contacts"] for r in rows)}; touch-downs '
              f'{sum(r[mode]["touchdowns"] for r in rows)}; arm stops '
              f'{sum(r[mode]["stops"] for r in rows)}')
        if mode != 'direct':
            dm = np.array([r[mode]['decision_ms'] for r in rows])
            print(f'{mode} decision (candidates, mask, policy and full plans), per-sequence '
                  f'median: {mmm(dm)} ms')


if __name__ == '__main__':
    main()
