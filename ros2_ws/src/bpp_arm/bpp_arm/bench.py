"""`bpp bench arm`: cycle time per pick-and-place, planning time, IK coverage of the containers.

Everything runs in the cell's CellLayout of n containers (bpp_arm.layout: one by default, two
with the second mirrored on the arm's -y side) with the default limits (anchors.md: UR10
velocities, 5 rad/s^2, jerk 1000 rad/s^3). Each cycle starts and ends at the ready pose above
the pick station; every container gets the same sample of placements, so their figures compare.
"""

from __future__ import annotations

import math
import time

import numpy as np

from bpp_arm.layout import CellLayout, READY_BRANCH
from bpp_arm.planning import (CollisionError, PHASES, PickPlaceConfig, plan_pick_and_place,
                              PlanningError)


def random_placements(layout: CellLayout, n: int, seed: int = 0
                      ) -> list[tuple[np.ndarray, float, float, float, np.ndarray]]:
    """n placements spread over a container: (box centre in the container frame, height,
    yaw in the container frame, stack top under the box, size), boxes 0.1-0.4 m a side."""
    rng = np.random.default_rng(seed)
    length, width, height = layout.container_size
    out = []
    for _ in range(n):
        size = rng.uniform(0.1, 0.4, size=3)
        yaw = float(rng.choice([0.0, math.pi / 2]))
        ext = size[[1, 0, 2]] if yaw else size
        floor = float(rng.uniform(0.0, height - ext[2]))
        centre = np.array([rng.uniform(ext[0] / 2, length - ext[0] / 2),
                           rng.uniform(ext[1] / 2, width - ext[1] / 2), floor + ext[2] / 2])
        out.append((centre, float(ext[2]), yaw, floor, size))
    return out


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, float)
    if a.size == 0:
        return {}
    return {'n': int(a.size), 'min': float(a.min()), 'p10': float(np.percentile(a, 10)),
            'median': float(np.median(a)), 'mean': float(a.mean()),
            'p90': float(np.percentile(a, 90)), 'max': float(a.max())}


def plan_into(layout: CellLayout, config: PickPlaceConfig, centre: np.ndarray, height: float,
              yaw: float, container: int = 0, size: np.ndarray | None = None,
              q_start: np.ndarray | None = None, scene=None, stacks=None):
    """Plan a pick-and-place from the pick station into a container, as the arm node does:
    the box centre and yaw in the container's frame, the transfer clearing that container's
    walls and any other it passes over. From and back to the ready pose by default. scene: a
    bpp_arm.collision.PlanningScene (its stacks already set; stacks: the same heightmaps for
    the transfer height): the links, the tool and the parcel are checked against it."""
    ready = layout.ready_q(config.robot) if q_start is None else q_start
    top, obstacles = layout.transfer_obstacles(container, stacks)
    radius = 0.0 if size is None else 0.5 * float(math.hypot(size[0], size[1]))
    box = None
    if scene is not None:
        # The parcel's own size (along tool0 x, y: the tool turns with it).
        box = tuple(float(v) for v in size) if size is not None else (0.0, 0.0, height)
    return plan_pick_and_place(
        layout.pick_tcp(height), layout.place_tcp(centre, height, container),
        layout.place_yaw(yaw, container), pick_yaw=layout.pick_yaw, box_height=height,
        obstacle_top_z=top, obstacles=obstacles, parcel_radius=radius, q_start=ready,
        config=config, scene=scene, box_size=box)


def _cycles(layout: CellLayout, config: PickPlaceConfig, n: int, seed: int, container: int,
            scene=None) -> dict:
    durations, planning, cpu, failures = [], [], [], []
    cpu_all, refused = [], []
    phase_time: dict[str, list[float]] = {p: [] for p in PHASES}
    ready = layout.ready_q(config.robot)
    for centre, h, yaw, _floor, size in random_placements(layout, n, seed):
        # random_placements' size is along the box's own axes; ext is along the container's.
        ext = size[[1, 0, 2]] if yaw else size
        cpu_start = time.process_time()
        try:
            plan = plan_into(layout, config, centre, h, yaw, container, size, ready, scene)
        except CollisionError as exc:
            cpu_all.append(time.process_time() - cpu_start)
            failures.append(f'container {container}: {exc}')
            refused.append((exc.link, exc.obstacle, centre.round(3).tolist(),
                            ext.round(3).tolist()))
            continue
        except PlanningError as exc:
            cpu_all.append(time.process_time() - cpu_start)
            failures.append(f'container {container}: {exc}')
            continue
        cpu.append(time.process_time() - cpu_start)
        cpu_all.append(cpu[-1])
        durations.append(plan.duration)
        planning.append(plan.planning_time)
        for name, start, end in plan.phases:
            phase_time[name].append(end - start)
    return {'durations': durations, 'planning': planning, 'cpu': cpu, 'failures': failures,
            'phases': phase_time, 'cpu_all': cpu_all, 'refused': refused}


def _cycle_summary(raw: dict) -> dict:
    return {'cycle_time_s': _stats(raw['durations']),
            'planning_time_ms': _stats([1e3 * p for p in raw['planning']]),
            'planning_cpu_ms': _stats([1e3 * p for p in raw['cpu']]),
            'planning_cpu_ms_all': _stats([1e3 * p for p in raw['cpu_all']]),
            'phase_median_s': {k: float(np.median(v)) for k, v in raw['phases'].items() if v},
            'planned': len(raw['durations']), 'failed': len(raw['failures']),
            'failures': raw['failures'][:5], 'refused': raw['refused']}


def cycle_times(layout: CellLayout, config: PickPlaceConfig, n: int, seed: int = 0,
                scene=None) -> dict:
    """Plan n pick-and-places into each container from and back to the ready pose (the same
    n placements in every container): durations and planning times over all, and per
    container under 'per_container'. scene: every plan collision-checked against it (the
    containers empty: each box is planned as if on a column of its own)."""
    raws = [_cycles(layout, config, n, seed, k, scene) for k in range(layout.n_containers)]
    merged = {key: [v for raw in raws for v in raw[key]]
              for key in ('durations', 'planning', 'cpu', 'failures', 'cpu_all', 'refused')}
    merged['phases'] = {p: [v for raw in raws for v in raw['phases'][p]] for p in PHASES}
    out = _cycle_summary(merged)
    out['per_container'] = [_cycle_summary(raw) for raw in raws]
    return out


def _share(reached: int, total: int) -> dict:
    return {'poses': int(total), 'reachable': int(reached),
            'coverage': reached / total if total else 0.0}


def ik_coverage(layout: CellLayout, config: PickPlaceConfig, cell: float = 0.1) -> dict:
    """Share of every container's cells x stack heights x {0, pi/2} yaw whose place pose has an
    IK solution within the joint limits (vectorised closed form): over all containers, and
    per container (with the share the ready pose's IK branch reaches alone)."""
    per = []
    for k in range(layout.n_containers):
        reached = layout.reachable(k, cell, config.robot)
        branch = layout.reachable(k, cell, config.robot, branch=READY_BRANCH)
        per.append({**_share(int(reached.sum()), reached.size),
                    'ready_branch_coverage': float(branch.mean())})
    out = _share(sum(c['reachable'] for c in per), sum(c['poses'] for c in per))
    out['per_container'] = per
    return out


def plan_coverage(layout: CellLayout, config: PickPlaceConfig, cell: float = 0.1) -> dict:
    """Share of the same grid (yaw 0, a one-cell-high box) for which a full plan succeeds, over
    all containers and per container."""
    ready = layout.ready_q(config.robot)
    per = []
    for k in range(layout.n_containers):
        ok, total = 0, 0
        for top in layout.workspace_points(cell):
            total += 1
            try:
                plan_into(layout, config, top - [0.0, 0.0, cell / 2], cell, 0.0, k,
                          np.array([cell, cell, cell]), ready)
                ok += 1
            except PlanningError:
                pass
        per.append({'poses': total, 'planned': ok, 'coverage': ok / total if total else 0.0})
    total, ok = sum(c['poses'] for c in per), sum(c['planned'] for c in per)
    return {'poses': total, 'planned': ok, 'coverage': ok / total if total else 0.0,
            'per_container': per}


def collision_free_coverage(layout: CellLayout, config: PickPlaceConfig, scene,
                            cell: float = 0.1) -> dict:
    """Share of every container's cells x stack heights x yaws 0, pi/2 where a full
    pick-and-place of a one-cell box clears the planning scene (links, tool and parcel): the
    container filled level to the stack height, the box set on it in that cell. Per container
    and height, per yaw; the refusals by (link, obstacle); the lowest stack top reached per
    cell (inf: none)."""
    ready = layout.ready_q(config.robot)
    length, width, height = layout.container_size
    xs = np.arange(cell / 2, length, cell)
    ys = np.arange(cell / 2, width, cell)
    tops = np.arange(1, int(math.floor(height / cell + 1e-9)) + 1) * cell
    size = np.array([cell, cell, cell])
    per = []
    for k in range(layout.n_containers):
        ok = np.zeros((len(tops), 2, len(xs), len(ys)), dtype=bool)
        why: dict[str, int] = {}
        for h_i, top in enumerate(tops):
            floor = top - cell
            stacks = [None] * layout.n_containers
            if floor > 0:
                stacks[k] = np.full((int(round(length / 0.01)), int(round(width / 0.01))),
                                    floor)
            scene.set_stacks(stacks)
            for y_i, yaw in enumerate((0.0, math.pi / 2)):
                for i, x in enumerate(xs):
                    for j, y in enumerate(ys):
                        try:
                            plan_into(layout, config, np.array([x, y, floor + cell / 2]), cell,
                                      yaw, k, size, ready, scene, stacks)
                            ok[h_i, y_i, i, j] = True
                        except CollisionError as exc:
                            key = f'{exc.link} / {exc.obstacle}'
                            why[key] = why.get(key, 0) + 1
                        except PlanningError:
                            why['no plan without collisions either'] = \
                                why.get('no plan without collisions either', 0) + 1
        scene.set_stacks(None)
        lowest = np.full((2, len(xs), len(ys)), np.inf)
        for h_i in range(len(tops) - 1, -1, -1):
            lowest[ok[h_i]] = tops[h_i]
        inner = ok[:, :, 1:-1, 1:-1]   # the cells not against a wall
        per.append({'poses': int(ok.size), 'reachable': int(ok.sum()),
                    'coverage': float(ok.mean()),
                    'inner_poses': int(inner.size), 'inner_reachable': int(inner.sum()),
                    'by_height_yaw': {f'{t:.1f}': [float(ok[h_i, 0].mean()),
                                                   float(ok[h_i, 1].mean())]
                                      for h_i, t in enumerate(tops)},
                    'refused_by': dict(sorted(why.items(), key=lambda kv: -kv[1])),
                    'lowest_top_m': lowest.tolist()})
    total = sum(c['poses'] for c in per)
    reached = sum(c['reachable'] for c in per)
    return {'poses': total, 'reachable': reached, 'coverage': reached / total if total else 0.0,
            'cell_m': cell, 'per_container': per}


def fk_accuracy(n: int = 200, seed: int = 0) -> dict:
    """Largest difference between the DH forward kinematics and PyBullet's FK of the URDF
    (tool0 in base) over n random configurations, and the IK round-trip error, per variant."""
    import pybullet as pb

    from bpp_arm.kinematics import forward, inverse_all, JOINT_NAMES, pose_error
    from bpp_arm.urdf import ur10_urdf_path

    rng = np.random.default_rng(seed)
    out = {}
    client = pb.connect(pb.DIRECT)
    try:
        for variant in ('ur10', 'ur10e'):
            body = pb.loadURDF(ur10_urdf_path(variant), useFixedBase=True,
                               physicsClientId=client)
            info = [pb.getJointInfo(body, j, physicsClientId=client)
                    for j in range(pb.getNumJoints(body, physicsClientId=client))]
            joints = {i[1].decode(): i[0] for i in info}
            links = {i[12].decode(): i[0] for i in info}

            def link_pose(link: str) -> np.ndarray:
                state = pb.getLinkState(body, links[link], computeForwardKinematics=True,
                                        physicsClientId=client)
                t = np.eye(4)
                t[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(state[5]), (3, 3))
                t[:3, 3] = state[4]
                return t

            fk_dp = fk_dr = ik_dp = ik_dr = 0.0
            for q in rng.uniform(-math.pi, math.pi, size=(n, 6)):
                for name, value in zip(JOINT_NAMES, q):
                    pb.resetJointState(body, joints[name], value, physicsClientId=client)
                urdf = np.linalg.inv(link_pose('base')) @ link_pose('tool0')
                dp, dr = pose_error(urdf, forward(q, variant))
                fk_dp, fk_dr = max(fk_dp, dp), max(fk_dr, dr)
                for sol in inverse_all(forward(q, variant), variant, wrist_3_default=q[5]):
                    dp, dr = pose_error(forward(sol, variant), urdf)
                    ik_dp, ik_dr = max(ik_dp, dp), max(ik_dr, dr)
            pb.removeBody(body, physicsClientId=client)
            out[variant] = {'configs': n, 'fk_max_mm': 1e3 * fk_dp,
                            'fk_max_deg': math.degrees(fk_dr), 'ik_max_mm': 1e3 * ik_dp,
                            'ik_max_deg': math.degrees(ik_dr)}
    finally:
        pb.disconnect(client)
    return out


def bench(quick: bool = False, n_containers: int = 1) -> dict:
    from bpp_arm.collision import PlanningScene
    from bpp_arm.layout import container_origins

    layout = CellLayout.for_cell(n_containers)
    config = PickPlaceConfig(tcp_offset=layout.tcp_offset)
    n = 20 if quick else 200
    start = time.perf_counter()
    results = {'layout': {'n_containers': layout.n_containers,
                          'container_size_m': layout.container_size,
                          'container_poses_in_base': layout.container_poses,
                          'container_origins_world': container_origins(n_containers),
                          'pick_station_in_base': layout.pick_station,
                          'tcp_offset_m': layout.tcp_offset},
               'cycles': cycle_times(layout, config, n),
               'ik_coverage': ik_coverage(layout, config)}
    with PlanningScene(layout, config.robot) as scene:
        results['cycles_checked'] = cycle_times(layout, config, n, scene=scene)
        results['collision_free_coverage'] = collision_free_coverage(
            layout, config, scene, cell=0.2 if quick else 0.1)
    if not quick:
        results['plan_coverage'] = plan_coverage(layout, config)
        results['fk_vs_pybullet'] = fk_accuracy()
    cycles = results['cycles']
    c, p = cycles['cycle_time_s'], cycles['planning_time_ms']
    where = 'the default container' if n_containers == 1 else \
        f'{n_containers} containers, the same {n} placements in each'
    print(f'arm: {cycles["planned"]} pick-and-places planned, {cycles["failed"]} failed '
          f'({where}, ready pose to ready pose)')
    if c:
        print('  cycle time s     min {min:.2f}  p10 {p10:.2f}  median {median:.2f}  '
              'mean {mean:.2f}  p90 {p90:.2f}  max {max:.2f}'.format(**c))
        if n_containers > 1:
            for k, per in enumerate(cycles['per_container']):
                if per['cycle_time_s']:
                    print(f'    container {k}    ' + 'median {median:.2f}  p10 {p10:.2f}  '
                          'p90 {p90:.2f}  max {max:.2f}'.format(**per['cycle_time_s'])
                          + f'  ({per["planned"]} planned, {per["failed"]} failed)')
        print('  planning ms      min {min:.1f}  median {median:.1f}  p90 {p90:.1f}  '
              'max {max:.1f}  (wall clock; target <= 20)'.format(**p))
        print('  planning cpu ms  min {min:.1f}  median {median:.1f}  p90 {p90:.1f}  '
              'max {max:.1f}  (process CPU time: less sensitive to a loaded machine)'.format(
                  **cycles['planning_cpu_ms']))
        print('  phase median s   ' + '  '.join(
            f'{k} {v:.2f}' for k, v in cycles['phase_median_s'].items()))
    _print_checked(results, n_containers)
    ik = results['ik_coverage']
    every = ', all containers' if n_containers > 1 else ''
    print(f'  IK coverage      {ik["reachable"]}/{ik["poses"]} = {100 * ik["coverage"]:.1f}% '
          f'(0.1 m cells x stack heights x 2 yaws{every})')
    for k, per in enumerate(ik['per_container'] if n_containers > 1 else []):
        print(f'    container {k}    {per["reachable"]}/{per["poses"]} = '
              f'{100 * per["coverage"]:.1f}%  (ready IK branch {READY_BRANCH} alone: '
              f'{100 * per["ready_branch_coverage"]:.1f}%)')
    if 'plan_coverage' in results:
        pc = results['plan_coverage']
        print(f'  plan coverage    {pc["planned"]}/{pc["poses"]} = {100 * pc["coverage"]:.1f}% '
              f'(same grid, yaw 0, 0.1 m box, full plan)')
        for k, per in enumerate(pc['per_container'] if n_containers > 1 else []):
            print(f'    container {k}    {per["planned"]}/{per["poses"]} = '
                  f'{100 * per["coverage"]:.1f}%')
    for variant, acc in results.get('fk_vs_pybullet', {}).items():
        print(f'  {variant} vs URDF  FK max {acc["fk_max_mm"]:.2e} mm {acc["fk_max_deg"]:.2e} '
              f'deg; every IK solution max {acc["ik_max_mm"]:.2e} mm {acc["ik_max_deg"]:.2e} '
              f'deg ({acc["configs"]} random configurations, PyBullet FK of the URDF)')
    results['bench_time_s'] = time.perf_counter() - start
    return results


def _print_checked(results: dict, n_containers: int) -> None:
    cc = results['cycles_checked']
    print(f'  with collision checks (links, tool and parcel vs every container, the conveyor, '
          f'the pedestal; 1 cm clearance): {cc["planned"]} planned, {cc["failed"]} refused')
    if cc['planning_cpu_ms']:
        print('  planning cpu ms  min {min:.1f}  median {median:.1f}  p90 {p90:.1f}  '
              'max {max:.1f}  (planned ones; target median <= 50)'.format(
                  **cc['planning_cpu_ms']))
        print('  planning cpu ms  median {median:.1f}  p90 {p90:.1f}  max {max:.1f}  (every '
              'attempt, refusals included)'.format(**cc['planning_cpu_ms_all']))
        print('  cycle time s     median {median:.2f}  p90 {p90:.2f}  max {max:.2f}'.format(
            **cc['cycle_time_s']))
    for k, per in enumerate(cc['per_container'] if n_containers > 1 else []):
        if per['planning_cpu_ms']:
            print(f'    container {k}    {per["planned"]} planned, {per["failed"]} refused, '
                  'planning cpu median {median:.1f} ms'.format(**per['planning_cpu_ms']))
    links: dict[str, int] = {}
    for link, obstacle, *_ in cc['refused']:
        links[f'{link} / {obstacle}'] = links.get(f'{link} / {obstacle}', 0) + 1
    if links:
        print('  refused by       ' + '; '.join(f'{k}: {v}' for k, v in links.items()))
    cf = results['collision_free_coverage']
    print(f'  collision-free coverage {cf["reachable"]}/{cf["poses"]} = '
          f'{100 * cf["coverage"]:.1f}% ({cf["cell_m"]:g} m cells x level stacks x 2 yaws, a '
          f'one-cell box set on the stack, full plan checked)')
    for k, per in enumerate(cf['per_container']):
        print(f'    container {k}    {per["reachable"]}/{per["poses"]} = '
              f'{100 * per["coverage"]:.1f}%; the cells not against a wall '
              f'{per["inner_reachable"]}/{per["inner_poses"]} = '
              f'{100 * per["inner_reachable"] / max(per["inner_poses"], 1):.1f}%')
        print('      by stack top m (yaw 0 / pi/2): ' + '  '.join(
            f'{t}: {100 * a:.0f}/{100 * b:.0f}%' for t, (a, b) in per['by_height_yaw'].items()))
        if per['refused_by']:
            print('      refused by   ' + '; '.join(
                f'{w}: {v}' for w, v in list(per['refused_by'].items())[:4]))
        lowest = np.minimum(*np.asarray(per['lowest_top_m']))
        print('      lowest stack top reached per cell, either yaw (rows: container x; '
              'columns: container y, y = 0 first; - none):')
        for row in lowest:
            cells = [' - ' if not np.isfinite(v) else f'{v:.1f}' for v in row]
            print('        ' + ' '.join(cells))


def node_bench(speed_percent: float = 100.0) -> list[dict]:
    """The arm node's ExecutePlacement goals against the fake UR driver, in this process."""
    from bpp_arm.fake_driver import measure_node_cycles

    places = [(0.6, 0.4, 0.2), (0.2, 0.6, 0.5), (1.0, 0.2, 0.3), (0.3, 0.2, 0.6)]
    runs = measure_node_cycles(places, speed_percent)
    print(f'arm node vs fake driver ({speed_percent:.0f}% speed scaling, box tops in '
          f'container_0, 0.3 x 0.2 x 0.2 m box)')
    for r in runs:
        print(f'  place {tuple(r["place"])}: success {r["success"]}, cycle '
              f'{r["cycle_time_s"]:.2f} s, max tracking error {r["max_tracking_error_rad"]:.3f} '
              f'rad {r["reason"]}')
    return runs
