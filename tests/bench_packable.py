"""What robot-packability costs the agent, in time and in utilization: the same policy on the
same unseen metric cuts in the structured environment of the cell's container (1.2 x 0.8 x
0.8 m at 1 cm, the agent node's settings: `com`, `yaw`, extreme points, 2 cm placement margin),
decided as the agent node decides, with the robot-packable mask and refine loop
(bpp_sim.robot_packable with bpp_arm.reachability, as `robot_packable` true) and without.
Every parcel is decided in turn; one that fits nowhere goes to the reject lane (the demo's
protocol). When the arm reaches none of the extreme points, the extreme points of the region
it reaches are offered (`reachable_extremes`; `--no-extremes`: the reject lane). Prints per
sequence and min / median / max over them: utilization with and
without, the difference, the decision time (candidates, mask, policy and every swept check,
process CPU and wall), the swept checks per decision, and why the parcels that had a feasible
place were not placed (the part of the arm and the obstacle the first refusal names).

    source env.sh && python3 tests/bench_packable.py [--policy dqn|dbl|...] [--seeds A-B]
        [--arm-to-container M] [--base-raise M] [--tcp-offset M]

Not a test (no assertions): a measurement. No rclpy, no DDS. The structured env has no
physics: the figures are the mask's cost in placements, not the cell's (toppling, placement
error and the camera come on top in the demo).
"""

from __future__ import annotations

import argparse
from collections import Counter
import re
import time

import numpy as np

from bpp_agent.policy import make_policy, resolve_checkpoint, LEARNT
from bpp_arm import layout
from bpp_arm.layout import CellLayout
from bpp_arm.planning import PlanningError
from bpp_arm.reachability import PlaceChecker
from bpp_sim.packing.candidates import heightmap_candidates, heightmaps_after
from bpp_sim.packing.container import ContainerSpec
from bpp_sim.packing.datasets import metric_cut
from bpp_sim.robot_packable import packable_candidates, reach_mask, REFINE_TRIES, select

SIZE, CELL, MARGIN, RELEASE = (1.2, 0.8, 0.8), 0.01, 0.02, 0.01
SETTING = dict(orientations='yaw', rule='com', generator='extreme', support_ratio=0.8,
               tolerance=1, snap=1)
LOOKAHEAD = 5


def run(seed: int, policy, checker: PlaceChecker | None, quick_check: bool = True,
        agreement: dict | None = None, extremes: bool = True) -> dict:
    spec = ContainerSpec.from_metres(SIZE, CELL)
    seq = metric_cut(seed)
    cells = np.zeros((1,) + spec.shape, dtype=np.int32)
    policy.reset()
    volume, cpu, wall, checks, looks, fallback = 0.0, [], [], [], [], [0]
    lost: list[str] = []   # why each parcel with a feasible place was not placed
    sizes = [spec.box_cells(b.size, MARGIN) for b in seq.boxes]
    for n, b in enumerate(seq.boxes):
        t0, c0 = time.perf_counter(), time.process_time()
        box = sizes[n]
        cands, mask = heightmap_candidates(cells, box, spec.height, **SETTING)
        heights = [cells[0].astype(float) * CELL]
        tried, looked = [0], [0]

        def place(i: int) -> tuple[int, np.ndarray, int, tuple[float, float]]:
            c = cands.at(i)
            dx, dy, _ = c['size']
            centre = np.array([(c['x'] + dx / 2) * CELL, (c['y'] + dy / 2) * CELL,
                               c['z'] * CELL + b.size[2] / 2])
            return int(c['container']), centre, int(c['orientation'] != 0), c['grasp']

        def check(i: int) -> str | None:
            tried[0] += 1
            k, centre, yaw, grasp = place(i)
            try:
                checker.plan(k, centre, tuple(b.size), yaw, heights, RELEASE, grasp=grasp)
            except PlanningError as exc:
                return str(exc)
            return None

        def quick(i: int) -> str | None:
            looked[0] += 1
            k, centre, yaw, grasp = place(i)
            why = checker.descend_check(k, centre, tuple(b.size), yaw, heights, RELEASE,
                                        grasp=grasp)
            if agreement is not None:   # the full plan of the same choice, for the record
                try:
                    checker.plan(k, centre, tuple(b.size), yaw, heights, RELEASE, grasp=grasp)
                    planned = True
                except PlanningError:
                    planned = False
                agreement[(why is None, planned)] = agreement.get((why is None, planned), 0) + 1
            return why

        action = None
        if mask.any():
            if checker is not None:
                def reach(cs, m):
                    return reach_mask(checker, cs, m, CELL, b.size[2], RELEASE,
                                      SETTING['orientations'], heights, box_lw=b.size[:2])
                cands, mask, fell_back = packable_candidates(cands, mask, reach, cells, box,
                                                             spec.height, extremes, **SETTING)
                fallback[0] += fell_back
            if mask.any():
                nxt = np.array(sizes[n + 1:n + 1 + LOOKAHEAD], dtype=np.float32).reshape(-1, 3)
                obs = {'heightmaps': cells.astype(np.float32),
                       'box': np.asarray(box, dtype=np.float32), 'next_boxes': nxt}
                info = {'action_mask': mask, 'candidates': cands, 'container_ids': [0]}
                action, _, reasons = select(policy, obs, info, check if checker else None,
                                            REFINE_TRIES, quick=quick if quick_check else None)
                if action is None:
                    lost.append(refusal_kind(reasons[0]) if reasons else 'no choice planned')
            else:
                lost.append('the mask left no placement')
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
        checks.append(tried[0])
        looks.append(looked[0])
        if action is not None:
            cells = heightmaps_after(cells, cands)[action].astype(np.int32).reshape(cells.shape)
            volume += float(np.prod(b.size))
    return {'utilization': volume / float(np.prod(SIZE)), 'lost': lost,
            'cpu_ms': 1e3 * np.array(cpu),
            'wall_ms': 1e3 * np.array(wall), 'checks': np.array(checks),
            'looks': np.array(looks), 'extremes': fallback[0]}


def refusal_kind(reason: str) -> str:
    """What a refusal (a PlanningError's or the quick look's text) names: the part of the arm
    and the kind of obstacle, e.g. 'forearm_link / stack'."""
    m = re.search(r'(\w+_link|suction tool|held parcel)\W.*?(stack|wall|pedestal|conveyor|'
                  r'floor|arm\'s)', reason)
    return f'{m.group(1)} / {m.group(2)}' if m else reason[:60]


def mmm(values) -> str:
    v = np.asarray(values, dtype=float)
    return f'min {v.min():.3f} / median {np.median(v):.3f} / max {v.max():.3f}'


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--policy', default='dqn')
    ap.add_argument('--seeds', default='1000000-1000019')
    ap.add_argument('--no-quick', action='store_true',
                    help='without the quick descend check before the swept one')
    ap.add_argument('--no-extremes', action='store_true',
                    help='when the mask leaves none of the extreme points, the box goes to the '
                         'reject lane (default: the extreme points of the region the arm '
                         'reaches are offered, bpp_sim.robot_packable.reachable_extremes)')
    ap.add_argument('--tcp-offset', type=float, default=None,
                    help='the suction tool\'s length, tool0 to the cup face (m; default '
                         'bpp_arm.layout.DEFAULT_TCP_OFFSET)')
    ap.add_argument('--arm-to-container', type=float, default=None, metavar='M',
                    help='the arm-side wall this far from the base axis (m; default '
                         'bpp_arm.layout.ARM_TO_CONTAINER, the cell\'s)')
    ap.add_argument('--base-raise', type=float, default=0.0, metavar='M',
                    help='the UR10\'s base this much higher above the containers\' floors (m; '
                         'the pick station moves with it)')
    ap.add_argument('--profile', action='store_true',
                    help='run the masked episodes under cProfile and print where their time '
                         'went (the functions by cumulative time)')
    ap.add_argument('--agreement', action='store_true',
                    help='also plan in full every choice the quick check looks at, and print '
                         'how often the two agree (slower; the decision times then include it)')
    args = ap.parse_args()
    a, _, b = args.seeds.partition('-')
    seeds = list(range(int(a), int(b or a) + 1))
    kwargs = {}
    if args.policy in LEARNT:
        kwargs['checkpoint'] = resolve_checkpoint(args.policy, None, (120, 80), rule='com',
                                                  orientations='yaw', candidates='extreme')
    policy = make_policy(args.policy, **kwargs)
    layout.move_cell(args.arm_to_container, args.base_raise)
    fields = {} if args.tcp_offset is None else {'tcp_offset': args.tcp_offset}
    checker = PlaceChecker(CellLayout.for_cell(1, SIZE, **fields))
    rows, cpu, wall, checks, looks, extremes, lost = [], [], [], [], [], 0, Counter()
    agreement = {} if args.agreement else None
    profiler = None
    if args.profile:
        import cProfile
        profiler = cProfile.Profile()
    try:
        for s in seeds:
            free = run(s, policy, None)
            if profiler is not None:
                profiler.enable()
            packable = run(s, policy, checker, not args.no_quick, agreement,
                           not args.no_extremes)
            if profiler is not None:
                profiler.disable()
            rows.append((s, free['utilization'], packable['utilization']))
            cpu.append(packable['cpu_ms'])
            wall.append(packable['wall_ms'])
            checks.append(packable['checks'])
            looks.append(packable['looks'])
            extremes += packable['extremes']
            lost.update(packable['lost'])
            chose = (packable['checks'] + packable['looks']) > 0
            print(f'{s}: utilization {free["utilization"]:.3f} without the mask, '
                  f'{packable["utilization"]:.3f} with it; {int(chose.sum())} of '
                  f'{len(chose)} parcels offered a choice, their decision median '
                  f'{np.median(packable["cpu_ms"][chose]):.1f} ms CPU', flush=True)
    finally:
        checker.close()
    u = np.array([(r[1], r[2]) for r in rows])
    print(f'policy {args.policy}, {len(seeds)} sequences (seeds {seeds[0]}-{seeds[-1]})')
    print(f'utilization without the mask: {mmm(u[:, 0])}')
    print(f'utilization with the mask:    {mmm(u[:, 1])}')
    print(f'with - without (points):      {mmm(100 * (u[:, 1] - u[:, 0]))}; mean '
          f'{100 * (u[:, 1] - u[:, 0]).mean():+.2f}')
    print(f'parcels with a feasible place the arm did not place: {sum(lost.values())} ('
          + ', '.join(f'{n} {kind}' for kind, n in lost.most_common()) + ')')
    cpu, wall, checks = np.concatenate(cpu), np.concatenate(wall), np.concatenate(checks)
    looks = np.concatenate(looks)
    print(f'decision with the mask, {len(cpu)} decisions: process CPU median {np.median(cpu):.1f}'
          f' ms (p90 {np.percentile(cpu, 90):.1f}, max {cpu.max():.1f}); wall median '
          f'{np.median(wall):.1f} ms (p90 {np.percentile(wall, 90):.1f}, max {wall.max():.1f})')
    print(f'swept checks per decision: median {np.median(checks):.0f}, mean {checks.mean():.2f}'
          f', max {checks.max()}; quick descend looks: mean {looks.mean():.2f}, max '
          f'{looks.max()}; decisions with neither (nothing feasible and reachable): '
          f'{int(((checks + looks) == 0).sum())}; decisions offered the reachable extreme '
          f'points (the extreme points all out of reach): {extremes}')
    if profiler is not None:
        import pstats
        pstats.Stats(profiler).sort_stats('cumulative').print_stats(25)
    if agreement is not None:
        keys = ((False, False), (False, True), (True, False), (True, True))
        a = {k: agreement.get(k, 0) for k in keys}
        print(f'quick check against the full plan: refused {a[False, False] + a[False, True]}'
              f' (the full plan failed {a[False, False]} of them), passed '
              f'{a[True, False] + a[True, True]} (the full plan failed {a[True, False]})')
    chosen = (checks + looks) > 0
    print(f'decisions the policy made ({int(chosen.sum())}): process CPU median '
          f'{np.median(cpu[chosen]):.1f} ms (p90 {np.percentile(cpu[chosen], 90):.1f}), wall '
          f'median {np.median(wall[chosen]):.1f} ms (p90 {np.percentile(wall[chosen], 90):.1f})')


if __name__ == '__main__':
    main()
