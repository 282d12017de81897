"""`bpp bench physics`: speed and fidelity figures of the PyBullet cell (printed, not asserted).

1. Direct-mode placements per second with 40 boxes in the container: release + settle alone,
   and with the closed-loop observation (depth render + heightmap). Target >= 10/s.
2. Depth render + heightmap time at 320x240 and 640x480 (40 boxes in view).
3. Blind cells against camera height (a fixed layout with tall boxes near the walls).
4. Structured vs physics utilization of DBL (per candidate generator, `com` and `stack`) and of
   each shipped DQN and the cell's PPO on the same unseen sequences: the ratio and its spread
   over sequences (min, median, max), toppled / fallen share, false accepts (placements the
   rule accepted that topple, fall or move > 2 cm), believed-vs-observed height error.
   Targets: ratio >= 0.97 overall and >= 0.92 per sequence, toppled + fallen <= 1%, false
   accepts <= 2%.
5. The gap report: for each physics episode that ended before its structured twin, the first
   no-fit box and the observed-vs-believed heightmap difference under its best footprint.
"""

from __future__ import annotations

import time

import numpy as np

from bpp_sim.packing import datasets
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.physics.camera import CameraParams
from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.env import PhysicsOptions, PhysicsPacking
from bpp_sim.physics.parcels import ParcelSpec


def _layered_cell(n_boxes: int, camera: CameraParams | None = None,
                  seed: int = 0) -> tuple[Cell, np.random.Generator, int]:
    """A cell with n_boxes 0.2 x 0.2 x 0.15 m boxes stacked in 6 x 4 layers, settled."""
    cell = Cell(CellConfig(camera=camera or CameraParams()))
    rng = np.random.default_rng(seed)
    for n in range(n_boxes):
        layer, k = divmod(n, 24)
        i, j = divmod(k, 4)
        centre = np.array([0.1 + 0.2 * i, 0.1 + 0.2 * j, 0.075 + 0.15 * layer])
        cell.place_direct(ParcelSpec.from_size(f'f{n}', (0.2, 0.2, 0.15)), 0, centre, 0.0, rng)
        cell.settle()
    return cell, rng, n_boxes


def placement_rate(n_in: int = 40, n_timed: int = 8, observe: bool = False
                   ) -> tuple[float, float]:
    """Placements per second onto a container already holding n_in boxes: per wall-clock
    second and per CPU second of this process (the machine may be shared)."""
    cell, rng, n = _layered_cell(n_in)
    start, cpu = time.perf_counter(), time.process_time()
    for m in range(n_timed):
        k = n + m
        layer, idx = divmod(k, 24)
        i, j = divmod(idx, 4)
        centre = np.array([0.1 + 0.2 * i, 0.1 + 0.2 * j, 0.075 + 0.15 * layer])
        cell.place_direct(ParcelSpec.from_size(f't{m}', (0.2, 0.2, 0.15)), 0, centre, 0.0, rng)
        cell.settle()
        cell.outcomes()
        if observe:
            cell.observe(0, (120, 80), 0.01, min_coverage=0.3)
    rate = n_timed / (time.perf_counter() - start)
    rate_cpu = n_timed / (time.process_time() - cpu)
    cell.close()
    return rate, rate_cpu


def observation_ms(width: int, height: int, repeats: int) -> tuple[float, float, float]:
    """Median (render, heightmap, render CPU) milliseconds for a 40-box container."""
    from bpp_sim.physics.heightmap import heightmap_from_depth
    cell, _, _ = _layered_cell(40, CameraParams(width=width, height=height))
    render, hm, cpu = [], [], []
    k = cell.cameras[0].camera_info()['k']
    t = cell.container_from_optical(0)
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        depth, _ = cell.render_depth(0)
        t1 = time.perf_counter()
        cpu.append(time.process_time() - c0)
        heightmap_from_depth(depth, k, t, (120, 80), 0.01, 0.8, min_coverage=0.3)
        t2 = time.perf_counter()
        render.append(t1 - t0)
        hm.append(t2 - t1)
    cell.close()
    return (1e3 * float(np.median(render)), 1e3 * float(np.median(hm)),
            1e3 * float(np.median(cpu)))


def blind_cells(mount_heights: tuple[float, ...]) -> dict[float, int]:
    """Blind cells (of 120 x 80) behind a fixed layout of tall boxes, per camera height."""
    out = {}
    layout = [((0.3, 0.2, 0.5), (0.0, 0.0)), ((0.2, 0.3, 0.6), (0.9, 0.4)),
              ((0.4, 0.2, 0.4), (0.4, 0.6)), ((0.2, 0.2, 0.3), (0.5, 0.3))]
    for h in mount_heights:
        cell = Cell(CellConfig(camera=CameraParams(mount_height=h)))
        rng = np.random.default_rng(0)
        for n, (size, (x, y)) in enumerate(layout):
            centre = np.array([x + size[0] / 2, y + size[1] / 2, size[2] / 2])
            cell.place_direct(ParcelSpec.from_size(f'k{n}', size), 0, centre, 0.0, rng)
            cell.settle()
        out[h] = cell.observe(0, (120, 80), 0.01).occluded_cells
        cell.close()
    return out


def _sequences(dataset: str, n: int, seed0: int = 0) -> list:
    kw = {} if dataset == 'metric-cut' else {'n': 150}
    return [datasets.generate(dataset, np.random.default_rng(seed0 + s), **kw) for s in range(n)]


def compare(dataset: str, rule: str, sequences: list, policy_name: str = 'dbl',
            options: PhysicsOptions | None = None, packing: dict | None = None,
            seeds: list[int] | None = None, **policy_kw) -> dict:
    """Structured and physics runs of one policy on the same sequences (`packing`: more
    PackingConfig fields, e.g. candidates, placement_margin). A learnt policy without a
    `checkpoint` takes the shipped one of the container's grid closest to the setting (the
    comparison may run it under rules it was not trained for). `seeds`: the sequences' own
    seeds, for the per-sequence rows (`per_sequence`) and the gap report (`early_ends`: every
    physics episode that ended on a box its structured twin placed, see `_early_end`)."""
    from bpp_agent.policy import LEARNT, make_policy, resolve_checkpoint
    packing = dict(packing or {})
    cfg = PackingConfig(stability=rule, **packing).for_sequence(sequences[0])
    if policy_name in LEARNT and 'checkpoint' not in policy_kw:
        policy_kw['checkpoint'] = resolve_checkpoint(
            policy_name, None, cfg.container_size, rule=cfg.stability,
            orientations=cfg.orientations, candidates=cfg.candidates, allow_mismatch=True)
    structured = StructuredPacking(cfg)
    physics = PhysicsPacking(cfg, physics=options)
    su, pu, boxes, bad, moved, accepted, gaps = [], [], 0, 0, 0, 0, []
    per_seq, early = [], []
    sim_time, sim_cpu = 0.0, 0.0
    for s, seq in enumerate(sequences):
        ends = {}
        for env, utils in ((structured, su), (physics, pu)):
            policy = make_policy(policy_name, **policy_kw)
            obs, info = env.reset(seed=s, options={'sequence': seq})
            policy.reset(s)
            done = False
            start, cpu = time.perf_counter(), time.process_time()
            while not done:
                action = policy.select(obs, info)[0] if info['action_mask'].any() else 0
                obs, _, done, _, info = env.step(action)
                if env is physics and info['physics']:
                    gaps.append(info['physics']['gap_mean_abs'])
            utils.append(env.utilization())
            ends[env is physics] = env.index
            if env is physics:
                sim_time += time.perf_counter() - start
                sim_cpu += time.process_time() - cpu
                rec = env.episode_record()['physics']
                boxes += len(rec['boxes'])
                accepted += len(rec['boxes'])
                bad += rec['counts']['toppled'] + rec['counts']['fallen']
                moved += rec['displaced']
        seed = seeds[s] if seeds is not None else s
        per_seq.append({'seed': seed, 'structured': su[-1], 'physics': pu[-1],
                        'ratio': pu[-1] / su[-1] if su[-1] > 0 else float('nan'),
                        'structured_end': ends[False], 'physics_end': ends[True]})
        if ends[True] < ends[False] and ends[True] < len(physics.cells):
            early.append({'seed': seed, **_early_end(physics)})
    physics.close()
    s_mean, p_mean = float(np.mean(su)), float(np.mean(pu))
    ratios = [r['ratio'] for r in per_seq]
    return {'dataset': dataset, 'rule': rule, 'policy': policy_name,
            'candidates': cfg.candidates, 'orientations': cfg.orientations,
            'placement_margin': cfg.placement_margin,
            'sequences': len(sequences), 'structured': s_mean, 'physics': p_mean,
            'ratio': p_mean / s_mean if s_mean > 0 else float('nan'),
            'ratio_min': float(np.min(ratios)), 'ratio_median': float(np.median(ratios)),
            'ratio_max': float(np.max(ratios)),
            # Sequences below the per-sequence target, and those packed exactly as structured.
            'below_target': int(sum(r < PER_SEQUENCE_TARGET for r in ratios)),
            'same': int(sum(bool(np.isclose(p['physics'], p['structured'], rtol=1e-9, atol=0.0))
                            for p in per_seq)),
            'boxes': boxes, 'toppled_or_fallen': bad, 'displaced': moved,
            'bad_share': bad / max(boxes, 1),
            'false_accept_share': (bad + moved) / max(accepted, 1),
            'gap_cells': float(np.mean(gaps)) if gaps else 0.0,
            'placements_per_s': boxes / sim_time if sim_time > 0 else 0.0,
            'placements_per_cpu_s': boxes / sim_cpu if sim_cpu > 0 else 0.0,
            'per_sequence': per_seq, 'early_ends': early}


def _early_end(env: PhysicsPacking) -> dict:
    """Why a physics episode ended: its first no-fit box, and the observed-vs-believed
    heightmap difference (cells) under the box's best footprint on the believed map (the
    env's generator and rule on the observation before the last step plus that box as
    planned; best = lowest, then closest to the origin: DBL's choice). No footprint there
    either: the layout itself left no room (the episode diverged earlier), not the last
    box's few millimetres."""
    from bpp_sim.packing.candidates import candidates_for_box
    cfg = env.config
    index = env.index
    mass = float(env.masses[index])
    out: dict = {'box': index, 'size': [int(v) for v in env.cells[index]]}
    for c in range(env.n_open):
        believed = env.believed[c]

        def stack_check(k, x, y, z, dx, dy, dz):  # the stack as it settled (env's structure)
            return env.structures[k].check(x, y, z, dx, dy, dz, mass, own_checked=True)

        points = None
        if cfg.candidates == 'corners-remembered':
            points = [np.array(p, dtype=np.intp).reshape(-1, 2) for p in env.corner_points]
        cands, mask = candidates_for_box(
            env.believed, env.cells[index], cfg.container_size[2],
            orientations=cfg.orientations, rule=cfg.stability, generator=cfg.candidates,
            support_ratio=cfg.support_ratio, containers=[c], corner_points=points,
            stack_check=stack_check, tolerance=env.tolerance,
            support_margin=cfg.support_margin)
        ok = np.flatnonzero(mask)
        if len(ok) == 0:
            continue
        best = ok[np.argmin(cands.x[ok] + cands.y[ok] + 100 * cands.z[ok])]
        cand = cands.at(int(best))
        x, y, (dx, dy, _) = cand['x'], cand['y'], cand['size']
        diff = env.heightmaps[c, x:x + dx, y:y + dy].astype(int) - believed[x:x + dx, y:y + dy]
        out.update(container=c, footprint=[x, y, dx, dy], believed_z=cand['z'],
                   observed_z=int(env.heightmaps[c, x:x + dx, y:y + dy].max()),
                   observed_min=int(env.heightmaps[c, x:x + dx, y:y + dy].min()),
                   diff_max=int(diff.max()), diff_min=int(diff.min()),
                   cells_differ=int((diff != 0).sum()), cells=dx * dy)
        return out
    out['footprint'] = None  # it fits nowhere in the belief either
    return out


def _print_compare(rows: list[dict]) -> None:
    print(f'{"data":10} {"rule":13} {"policy":6} {"cands":8} {"margin":>6} {"seq":>3} '
          f'{"struct":>7} {"phys":>7} {"ratio":>6} {"min":>6} {"median":>6} {"max":>6} '
          f'{"<0.92":>5} {"same":>4} '
          f'{"boxes":>5} {"top+fall":>8} {"moved":>5} {"false-acc":>9} {"gap":>6} '
          f'{"pl/s":>5} {"/cpu-s":>6}')
    for r in rows:
        print(f'{r["dataset"]:10} {r["rule"]:13} {r["policy"]:6} {r["candidates"]:8} '
              f'{r["placement_margin"]:6.3f} {r["sequences"]:3d} '
              f'{100 * r["structured"]:6.1f}% {100 * r["physics"]:6.1f}% {r["ratio"]:6.3f} '
              f'{r.get("ratio_min", float("nan")):6.3f} '
              f'{r.get("ratio_median", float("nan")):6.3f} '
              f'{r.get("ratio_max", float("nan")):6.3f} '
              f'{r.get("below_target", -1):5d} {r.get("same", -1):4d} '
              f'{r["boxes"]:5d} {100 * r["bad_share"]:7.1f}% {r["displaced"]:5d} '
              f'{100 * r["false_accept_share"]:8.1f}% {r["gap_cells"]:6.3f} '
              f'{r["placements_per_s"]:5.1f} {r["placements_per_cpu_s"]:6.1f}')


def _print_early_ends(rows: list[dict]) -> None:
    """The gap report: why each physics episode ended before its structured twin."""
    for r in rows:
        for e in r.get('early_ends', []):
            end = next(p for p in r['per_sequence'] if p['seed'] == e['seed'])
            head = (f'{r["dataset"]} {r["policy"]} {r["rule"]} {r["candidates"]} seed '
                    f'{e["seed"]}: physics ended at box {e["box"]} {e["size"]} (structured '
                    f'placed up to {end["structured_end"]}, ratio {end["ratio"]:.3f}); ')
            if e['footprint'] is None:
                print(head + 'no footprint in the believed map either')
                continue
            print(head + f'best believed footprint {e["footprint"]} at z {e["believed_z"]}: '
                  f'observed z {e["observed_min"]}..{e["observed_z"]}, observed - believed '
                  f'{e["diff_min"]:+d}..{e["diff_max"]:+d} cells, {e["cells_differ"]} of '
                  f'{e["cells"]} cells differ')


# What the fidelity section compares, on unseen sequences (seeds from EVAL_SEED0): DBL per
# candidate generator and rule on the metric parcels and on RS-125, then the shipped DQN of each
# dataset's container on the problem it was trained for.
EVAL_SEED0 = 1_000_000
PER_SEQUENCE_TARGET = 0.92   # physics / structured utilization, every sequence
FIDELITY_PROBLEMS = (('metric-cut', 'corners'), ('metric-cut', 'extreme'),
                     ('metric-cut', 'grid'), ('rs125', 'corners'))
FIDELITY_RULES = ('com', 'stack')
# The shipped learnt policies, each on the datasets it has a checkpoint for, as trained.
LEARNT_DATASETS = (('dqn', 'rs125'), ('dqn', 'metric-cut'), ('ppo', 'metric-cut'))


def learnt_planning(name: str, sequence) -> tuple[str, dict]:
    """(rule, PackingConfig fields) the shipped `name` checkpoint (dqn or ppo) for this
    sequence's container was trained with, read from the checkpoint."""
    import importlib
    module = importlib.import_module(f'bpp_agent.{name}.checkpoint')
    grid = PackingConfig().for_sequence(sequence).container_size[:2]
    _, config, _ = module.load_policy(module.default_checkpoint(grid))
    packing = config.env.planning()
    return packing.pop('stability'), packing


def bench(quick: bool = False) -> dict:
    out: dict = {}
    timed = 4 if quick else 12
    rate, rate_cpu = placement_rate(40, timed, observe=False)
    obs, obs_cpu = placement_rate(40, timed, observe=True)
    print(f'direct mode, 40 boxes in the container (target >= 10/s): release + settle '
          f'{rate:.1f}/s ({rate_cpu:.1f} per CPU-s); with the depth observation {obs:.1f}/s '
          f'({obs_cpu:.1f} per CPU-s)')
    out.update(placements_per_s=rate, placements_per_cpu_s=rate_cpu,
               placements_per_s_observed=obs, placements_per_cpu_s_observed=obs_cpu)

    repeats = 3 if quick else 10
    for w, h in ((320, 240), (640, 480)):
        r_ms, h_ms, c_ms = observation_ms(w, h, repeats)
        print(f'depth {w}x{h}: render {r_ms:.1f} ms ({c_ms:.1f} ms CPU) + heightmap (120x80) '
              f'{h_ms:.1f} ms (median of {repeats})')
        out[f'render_ms_{w}x{h}'] = r_ms
        out[f'heightmap_ms_{w}x{h}'] = h_ms

    heights = (1.6, 2.5, 4.0) if quick else (1.6, 2.0, 2.5, 4.0, 6.0)
    blind = blind_cells(heights)
    print('blind cells (of 9600) behind a fixed layout, by camera height above the floor: '
          + ', '.join(f'{h:.1f} m: {n}' for h, n in blind.items()))
    out['blind_cells'] = {str(h): n for h, n in blind.items()}

    n_seq = {'metric-cut': 1 if quick else 20, 'rs125': 1 if quick else 6}
    rows = []
    for dataset, generator in FIDELITY_PROBLEMS[:1] if quick else FIDELITY_PROBLEMS:
        seqs = _sequences(dataset, n_seq[dataset], seed0=EVAL_SEED0)
        seeds = list(range(EVAL_SEED0, EVAL_SEED0 + len(seqs)))
        for rule in FIDELITY_RULES:
            rows.append(compare(dataset, rule, seqs, packing={'candidates': generator},
                                seeds=seeds))
    for name, dataset in () if quick else LEARNT_DATASETS:
        seqs = _sequences(dataset, n_seq[dataset], seed0=EVAL_SEED0)
        rule, packing = learnt_planning(name, seqs[0])
        rows.append(compare(dataset, rule, seqs, name, packing=packing,
                            seeds=list(range(EVAL_SEED0, EVAL_SEED0 + len(seqs)))))
    print(f'\nstructured vs physics (default placement error), the same unseen sequences and '
          f'seeds (from {EVAL_SEED0}); DBL per candidate generator and rule, then each shipped '
          'DQN and the cell\'s PPO as trained; ratio = physics / structured mean, then its '
          'min / median / max over the sequences, <0.92 the sequences below 0.92 and same those '
          'packed exactly as structured; false-acc = toppled + fallen + displaced > 2 cm, per '
          'placement accepted:')
    _print_compare(rows)
    print('\nwhy physics episodes ended before their structured twins (the gap report):')
    _print_early_ends(rows)
    out['compare'] = rows
    return out
