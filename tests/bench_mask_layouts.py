"""What the robot-packable mask costs DBL under other cell layouts and tools: the cell's layout,
the containers moved toward the arm, the base raised, a longer suction tool, each with the cup
held at the parcel's centre only or off its centre (the mask as it is). `bpp eval
--robot-packable` on unseen metric cuts in the structured env (the map and the tool's column,
no full plans), against the same cuts without the mask.

    source env.sh && python3 tests/bench_mask_layouts.py [--sequences N]

Not a test (no assertions): a measurement. Each variant runs in its own process (the layout is
module state: bpp_arm.layout's BASE_IN_WORLD, ARM_TO_CONTAINER and the layout's tcp_offset and
pick station), and builds its reachability map once (cached on disk like the cell's).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

# name: (arm-side wall from the base axis m, base raised m, tcp offset m, pick station x m)
VARIANTS = {
    "the cell's layout": (0.25, 0.0, 0.10, 0.95),
    'wall 0.20 m from the base': (0.20, 0.0, 0.10, 0.95),
    'base 0.10 m higher': (0.25, 0.10, 0.10, 0.95),
    'tool 0.20 m (pick station at 0.80 m)': (0.25, 0.0, 0.20, 0.80),
    'tool 0.25 m (pick station at 0.80 m)': (0.25, 0.0, 0.25, 0.80),
}
EVAL = ['--policy', 'dbl', '--dataset', 'metric-cut', '--stability', 'com', '--candidates',
        'extreme', '--placement-margin', '0.02']

CHILD = r'''
import sys
import bpp_arm.layout as layout
import bpp_sim.robot_packable as rp
dist, dz, tcp, pick_x, centred = (float(v) for v in sys.argv[1:6])
layout.move_cell(dist, dz)
for_cell = layout.CellLayout.for_cell.__func__
def patched(cls, *args, **fields):
    fields.setdefault('tcp_offset', tcp)
    fields.setdefault('pick_station', (pick_x, 0.0, -0.10))
    return for_cell(cls, *args, **fields)
layout.CellLayout.for_cell = classmethod(patched)
if centred:
    rp.GRASPS = rp.GRASPS[:1]
from bpp_agent.cli.main import main
sys.exit(main(['eval'] + sys.argv[6:]))
'''


def mean_utilization(out: str) -> float:
    with open(os.path.join(out, 'eval.json')) as f:
        results = json.load(f)['results']['metric-cut']
    return 100.0 * results['dbl']['utilization_mean']


def run(args: list[str], out: str) -> float:
    subprocess.run([sys.executable, '-c', CHILD, *args, *EVAL, '--out', out], check=True,
                   stdout=subprocess.DEVNULL)
    return mean_utilization(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--sequences', type=int, default=100)
    n = ['--sequences', str(ap.parse_args().sequences)]
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, '-m', 'bpp_agent.cli', 'eval', *EVAL, *n,
                        '--out', os.path.join(tmp, 'plain')], check=True,
                       stdout=subprocess.DEVNULL)
        plain = mean_utilization(os.path.join(tmp, 'plain'))
        print(f'DBL without the mask: {plain:.2f} %  ({n[1]} unseen metric cuts)')
        print(f'{"variant":40s} {"centred":>9s} {"off-centre":>11s}   (the mask on)')
        for k, (name, (dist, dz, tcp, pick_x)) in enumerate(VARIANTS.items()):
            row = []
            for centred in (1, 0):
                out = os.path.join(tmp, f'{k}_{centred}')
                row.append(run([str(dist), str(dz), str(tcp), str(pick_x), str(centred),
                                *n, '--robot-packable'], out))
            print(f'{name:40s} {row[0]:8.2f}% {row[1]:10.2f}%', flush=True)


if __name__ == '__main__':
    main()
