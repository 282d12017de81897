"""`bpp arm plan|bench`: plan a UR10 pick-and-place to a JSON trajectory; arm benchmarks."""

from __future__ import annotations

import argparse
import json
import math

HELP = 'UR10 pick-and-place: plan a trajectory to JSON (plan), cycle/planning/IK figures (bench)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='arm_command', metavar='{plan,bench}')
    plan = sub.add_parser('plan', help='plan a pick-and-place from the home pose',
                          description='Plan a full pick-and-place from the home pose between two '
                          'TCP positions in the UR base frame (m) and write the sampled '
                          'trajectory as JSON.')
    plan.add_argument('--pick', nargs=3, type=float, required=True, metavar=('X', 'Y', 'Z'),
                      help='TCP at the pick (the parcel top-face centre), base frame, m')
    plan.add_argument('--place', nargs=3, type=float, required=True, metavar=('X', 'Y', 'Z'),
                      help='TCP at the place (the top-face centre at its planned pose), m')
    plan.add_argument('--yaw', type=float, required=True, metavar='RAD',
                      help='parcel yaw at the place about base z (rad)')
    plan.add_argument('--pick-yaw', type=float, default=0.0, metavar='RAD',
                      help='parcel yaw at the pick (default 0)')
    plan.add_argument('--ur10e', action='store_true', help='UR10e parameters instead of UR10')
    plan.add_argument('--tcp-offset', type=float, default=None, metavar='M',
                      help='TCP distance along tool0 z (default: the cell suction tool, 0.1)')
    plan.add_argument('--box-height', type=float, default=0.0, metavar='M',
                      help='parcel height hanging below the TCP (default 0)')
    plan.add_argument('--obstacle-top', type=float, default=-math.inf, metavar='Z',
                      help='highest wall / stack top the transfer passes over, base z (m)')
    plan.add_argument('--clearance', type=float, default=0.05, metavar='M')
    plan.add_argument('--approach', type=float, default=0.10, metavar='M',
                      help='straight approach / retreat length (m)')
    plan.add_argument('--acceleration', type=float, default=None, metavar='RAD/S2',
                      help='joint acceleration limit (default 5)')
    plan.add_argument('--jerk', type=float, default=None, metavar='RAD/S3',
                      help='joint jerk limit (default 1000)')
    plan.add_argument('--velocity-scale', type=float, default=1.0, metavar='F',
                      help='fraction of the UR velocity limits, (0, 1]')
    plan.add_argument('--dt', type=float, default=0.02, metavar='S', help='sample period (s)')
    plan.add_argument('--out', required=True, metavar='FILE', help='trajectory JSON to write')
    bench = sub.add_parser('bench', help='cycle time, planning time (with and without the '
                           'collision checks), IK and collision-free coverage')
    bench.add_argument('--quick', action='store_true', help='fewer placements (smoke run)')
    bench.add_argument('--containers', type=int, default=1, metavar='N',
                       help='the cell layout of N containers (bpp_arm.layout; 2: a second '
                       'one mirrored on the arm\'s -y side); the figures per container and '
                       'over all (default 1)')
    bench.add_argument('--json', metavar='FILE', help='also write the figures to FILE')
    bench.add_argument('--node', action='store_true',
                       help='also run the arm node against the fake UR driver in this process '
                       '(ROS; 100%% speed scaling, four placements, about 30 s)')


def _plan(args: argparse.Namespace) -> int:
    from bpp_agent.cli import CommandError
    from bpp_arm.kinematics import HOME
    from bpp_arm.layout import DEFAULT_TCP_OFFSET
    from bpp_arm.planning import PickPlaceConfig, plan_pick_and_place, PlanningError
    from bpp_arm.timing import check_limits

    tcp_offset = DEFAULT_TCP_OFFSET if args.tcp_offset is None else args.tcp_offset
    if not (math.isfinite(tcp_offset) and tcp_offset >= 0):
        raise CommandError(f'--tcp-offset must be >= 0 m, got {tcp_offset}')
    if not (args.dt > 0):
        raise CommandError(f'--dt must be > 0 s, got {args.dt}')
    try:
        config = PickPlaceConfig(
            robot='ur10e' if args.ur10e else 'ur10', tcp_offset=tcp_offset,
            approach_height=args.approach, clearance=args.clearance,
            acceleration=args.acceleration, jerk=args.jerk, velocity_scale=args.velocity_scale,
            sample_dt=args.dt)
        config.limits()
        plan = plan_pick_and_place(args.pick, args.place, args.yaw, pick_yaw=args.pick_yaw,
                                   box_height=args.box_height,
                                   obstacle_top_z=args.obstacle_top, q_start=HOME,
                                   config=config)
    except (PlanningError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    report = check_limits(plan.trajectory, config.limits())
    document = {
        'robot': plan.robot,
        'frame': 'base',
        'joint_names': plan.trajectory.joint_names,
        'tcp_offset_m': plan.tcp_offset,
        'phases': [{'name': n, 't_start': a, 't_end': b} for n, a, b in plan.phases],
        'suction_on_s': plan.suction_on_time,
        'suction_off_s': plan.suction_off_time,
        'points': plan.trajectory.to_points(),
    }
    try:
        with open(args.out, 'w', encoding='utf-8') as f:
            json.dump(document, f)
    except OSError as exc:
        raise CommandError(f'cannot write {args.out}: {exc.strerror}') from None
    print(f'{plan.robot}: {len(plan.trajectory)} points, {plan.duration:.2f} s, planned in '
          f'{1e3 * plan.planning_time:.1f} ms; peak velocity {100 * report.velocity_use:.0f}% '
          f'and acceleration {100 * report.acceleration_use:.0f}% of the limits')
    print('  ' + '  '.join(f'{n} {b - a:.2f}' for n, a, b in plan.phases))
    print(f'  wrote {args.out}')
    return 0


def run(args: argparse.Namespace) -> int:
    from bpp_agent.cli import CommandError

    if args.arm_command == 'plan':
        return _plan(args)
    if args.arm_command == 'bench':
        from bpp_arm.bench import bench, node_bench
        from bpp_arm.layout import container_origins
        try:
            container_origins(args.containers)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        results = bench(quick=args.quick, n_containers=args.containers)
        if args.node:
            results['node'] = node_bench()
        if args.json:
            with open(args.json, 'w', encoding='utf-8') as f:
                json.dump(results, f, indent=2, default=float)
        return 0
    raise CommandError('choose a subcommand: bpp arm plan ... | bpp arm bench')
