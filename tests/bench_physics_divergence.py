"""Where the physics and the structured episode of one sequence first part, and why.

    source env.sh && python3 tests/bench_physics_divergence.py [SEQUENCES] [SEED0]
        [--rule com] [--candidates extreme] [--policy dbl] [--no-error]

Runs the same policy on the same metric-cut sequence in both envs side by side (reset seed =
the sequence's index, as `bpp bench physics` does) and prints, per sequence: the ratio, the
first box before which the observed map differs from the structured one (and by how many
cells), the first box the two place differently (both placements), and the physics outcome
of the box placed just before the map first differed (its displacement and tilt). Then the
spread of those box indices. Not a test (no assertions): a measurement for docs/physics.md.
No rclpy, no DDS. Default seeds 5,000,000+: diagnosis sequences, not the evaluation set.
"""

from __future__ import annotations

import argparse

import numpy as np

from bpp_agent.policy import make_policy
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.physics import bench
from bpp_sim.physics.env import PhysicsOptions, PhysicsPacking
from bpp_sim.physics.placement import PlacementErrorModel


def first_parting(seq, policy: str, seed: int,
                  structured: StructuredPacking, physics: PhysicsPacking) -> dict:
    envs = (structured, physics)
    policies = [make_policy(policy), make_policy(policy)]
    state = []
    for env, pol in zip(envs, policies):
        state.append(list(env.reset(seed=seed, options={'sequence': seq})))
        pol.reset(seed)
    done = [False, False]
    map_diff = choice_diff = None
    step = 0
    while not all(done):
        if map_diff is None and not any(done):
            cells = int((physics.heightmaps != structured.heightmaps).sum())
            if cells:
                map_diff = {'box': step, 'cells': cells}
        chosen = [None, None]
        for k, (env, pol) in enumerate(zip(envs, policies)):
            if done[k]:
                continue
            obs, info = state[k]
            feasible = info['action_mask'].any()
            action = pol.select(obs, info)[0] if feasible else 0
            chosen[k] = env._cands.at(action) if feasible else None
            obs, _, done[k], _, info = env.step(action)
            state[k] = [obs, info]
        if choice_diff is None and chosen[0] != chosen[1]:
            choice_diff = {'box': step, 'structured': chosen[0], 'physics': chosen[1]}
        step += 1
    out = {'structured': structured.utilization(), 'physics': physics.utilization(),
           'map': map_diff, 'choice': choice_diff}
    if map_diff is not None and map_diff['box'] > 0:
        before = physics.physical.get(map_diff['box'] - 1)
        if before is not None:
            out['cause'] = {'box': map_diff['box'] - 1, 'status': before['status'],
                            'displacement_m': float(before['displacement']),
                            'tilt_rad': float(before['tilt'])}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('sequences', type=int, nargs='?', default=10)
    parser.add_argument('seed0', type=int, nargs='?', default=5_000_000)
    parser.add_argument('--rule', default='com')
    parser.add_argument('--candidates', default='extreme')
    parser.add_argument('--policy', default='dbl')
    parser.add_argument('--no-error', action='store_true',
                        help='release without the pick chain error (no offset, no yaw error)')
    args = parser.parse_args()
    seqs = bench._sequences('metric-cut', args.sequences, seed0=args.seed0)
    cfg = PackingConfig(stability=args.rule, candidates=args.candidates).for_sequence(seqs[0])
    options = PhysicsOptions(placement_error=PlacementErrorModel(
        position_sigma=0.0, yaw_sigma=0.0)) if args.no_error else None
    structured, physics = StructuredPacking(cfg), PhysicsPacking(cfg, physics=options)
    maps, choices = [], []
    for s, seq in enumerate(seqs):
        r = first_parting(seq, args.policy, s, structured, physics)
        ratio = r['physics'] / r['structured'] if r['structured'] > 0 else float('nan')
        line = f'seed {args.seed0 + s}: ratio {ratio:.3f}'
        if r['map'] is None:
            line += '; the observed map equals the structured one before every box'
        else:
            maps.append(r['map']['box'])
            line += f'; maps first differ before box {r["map"]["box"]} ({r["map"]["cells"]} cells)'
            cause = r.get('cause')
            if cause:
                line += (f' after box {cause["box"]} {cause["status"]}, '
                         f'{1000 * cause["displacement_m"]:.1f} mm off its plan, tilt '
                         f'{np.rad2deg(cause["tilt_rad"]):.1f} deg')
        if r['choice'] is None:
            line += '; the same choice at every box'
        else:
            choices.append(r['choice']['box'])
            line += (f'; first different choice at box {r["choice"]["box"]}: structured '
                     f'{r["choice"]["structured"]}, physics {r["choice"]["physics"]}')
        print(line, flush=True)
    physics.close()
    n = len(seqs)
    print(f'\n{n - len(choices)} of {n} sequences: the same choice at every box; '
          f'{n - len(maps)} of {n}: the same map before every box')
    for name, boxes in (('first map difference', maps), ('first different choice', choices)):
        if boxes:
            print(f'{name}, box index min / median / max: {min(boxes)} / '
                  f'{float(np.median(boxes)):.0f} / {max(boxes)}')


if __name__ == '__main__':
    main()
