"""`bpp render`: pictures of the physics cell after packing some boxes with a policy."""

from __future__ import annotations

import argparse

HELP = ('save PNGs of the physics cell: an RGB view, the top-down depth, observed and '
        'believed heightmaps')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from bpp_sim.packing.stability import RULES

    parser.add_argument('--sequence', metavar='FILE',
                        help='sequence file (.json / .csv); default: --dataset from --seed')
    parser.add_argument('--dataset', default='metric-cut',
                        help='dataset generated when no --sequence is given (default '
                             '%(default)s)')
    parser.add_argument('--policy', default='dbl', help='policy that packs (default dbl)')
    parser.add_argument('--checkpoint', help='model file for --policy dqn')
    parser.add_argument('--stability', default='flat', choices=list(RULES))
    parser.add_argument('--resolution', type=float, default=0.01, metavar='M',
                        help='metres per cell for metric sequences (default %(default)s)')
    parser.add_argument('--boxes', type=int, default=None, metavar='N',
                        help='stop after N boxes (default: the whole episode)')
    parser.add_argument('--camera-height', type=float, default=None, metavar='M',
                        help='depth camera height above the container floor (m)')
    parser.add_argument('--camera-size', nargs=2, type=int, default=None,
                        metavar=('W', 'H'), help='depth image size (default 320 240)')
    parser.add_argument('--arm', action='store_true',
                        help='show the UR10 and the conveyor in the RGB view')
    parser.add_argument('--containers', type=int, default=1, metavar='N',
                        help='containers in the cell (bpp_arm.layout: 2 puts the second on the '
                        'arm\'s other side), packed in parallel; depth and heightmaps of '
                        'container k > 0 go to depth_k.png, heightmaps_k.png (default 1)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--out', required=True, metavar='DIR', help='output directory')


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from pathlib import Path

    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    from bpp_agent.cli import CommandError
    from bpp_agent.policy import make_policy
    from bpp_sim.packing import datasets
    from bpp_sim.packing.env import PackingConfig
    from bpp_sim.packing.sequence import SequenceError, load
    from bpp_sim.physics.env import PhysicsOptions, PhysicsPacking

    if args.boxes is not None and args.boxes < 0:
        raise CommandError(f'--boxes must be >= 0, got {args.boxes}')
    try:
        seq = load(args.sequence) if args.sequence else \
            datasets.generate(args.dataset, np.random.default_rng(args.seed))
    except (SequenceError, OSError, ValueError) as exc:
        raise CommandError(str(exc))
    opts = PhysicsOptions(floor_visual=True, with_arm=args.arm)
    cam = opts.camera
    try:
        if args.camera_height is not None:
            cam = replace(cam, mount_height=args.camera_height)
        if args.camera_size is not None:
            cam = replace(cam, width=args.camera_size[0], height=args.camera_size[1])
        opts = replace(opts, camera=cam)
        kw = {'checkpoint': args.checkpoint} if args.checkpoint else {}
        policy = make_policy(args.policy, **kw)
        multi = 'off' if args.containers == 1 else 'parallel'
        env = PhysicsPacking(PackingConfig(stability=args.stability,
                                           resolution=args.resolution,
                                           n_containers=args.containers,
                                           multi_container=multi).for_sequence(seq),
                             physics=opts)
    except ValueError as exc:
        raise CommandError(str(exc))
    try:
        obs, info = env.reset(seed=args.seed, options={'sequence': seq})
    except ValueError as exc:   # e.g. more containers than the arm reaches
        raise CommandError(str(exc))
    policy.reset(args.seed)
    done, n = False, 0
    while not done and (args.boxes is None or n < args.boxes):
        action = policy.select(obs, info)[0] if info['action_mask'].any() else 0
        obs, _, done, _, info = env.step(action)
        n += 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cell = env.cell
    plt.imsave(out / 'cell.png', cell.render_view(960, 720))
    written = ['cell.png']
    for k in range(len(cell.containers)):
        suffix = '' if k == 0 else f'_{k}'
        depth, _ = cell.render_depth(k)
        fig, ax = plt.subplots(figsize=(6.4, 4.8))
        im = ax.imshow(depth, cmap='viridis')
        ax.set_title(f'depth (m), {depth.shape[1]}x{depth.shape[0]}, camera '
                     f'{cell.cameras[k].params.mount_height:.1f} m above the floor'
                     + (f', container {k}' if len(cell.containers) > 1 else ''))
        fig.colorbar(im, ax=ax)
        fig.savefig(out / f'depth{suffix}.png', dpi=100, bbox_inches='tight')
        plt.close(fig)
        observed = env.observed_m[k] / env.cell_size
        believed = env.believed[k]
        height = env.config.container_size[2]
        fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
        titles = ('observed (camera, cells)', 'believed (plan, cells)', 'observed - believed')
        for ax, data, title in zip(axes, (observed, believed, observed - believed), titles):
            diff = title.startswith('observed -')
            im = ax.imshow(data, cmap='coolwarm' if diff else 'viridis',
                           vmin=-5 if diff else 0, vmax=5 if diff else height, origin='upper')
            ax.set_title(title + (f', container {k}' if len(cell.containers) > 1 else ''))
            ax.set_xlabel('y (cell)')
            ax.set_ylabel('x (cell)')
            fig.colorbar(im, ax=ax, fraction=0.046)
        fig.savefig(out / f'heightmaps{suffix}.png', dpi=100, bbox_inches='tight')
        plt.close(fig)
        written += [f'depth{suffix}.png', f'heightmaps{suffix}.png']
    rec = env.episode_record()
    env.close()
    counts = rec['physics']['counts']
    print(f'{n} steps, utilization {rec["utilization"]:.3f}, placed {counts["placed"]}, '
          f'toppled {counts["toppled"]}, fallen {counts["fallen"]}, '
          f'unplaced {len(rec["unplaced"])}; wrote {out}/' + ', '.join(written))
    return 0
