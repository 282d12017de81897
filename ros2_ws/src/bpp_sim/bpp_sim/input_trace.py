"""What reached the simulated world from outside, and at which simulated time.

In sync mode two runs of the same episode must see the same inputs at the same simulated
instants: a spawn, a placement, a trajectory (and when it started), a suction switch, a
rejection, a goal that ended without success. The cell node writes each as one JSON line
(`input_trace` parameter; `bpp demo` writes `cell_inputs.jsonl`), with the outcomes it gave,
so when two runs differ, `first_difference` (or `python -m bpp_sim.input_trace A B`) names the
first input that came at another simulated time or carried something else.

No ROS here.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
import sys
from typing import IO


class InputTrace:
    """Appends events as JSON lines, flushed one by one (a killed process loses none)."""

    def __init__(self, path: str | Path | None) -> None:
        self._file: IO[str] | None = None
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self._file = open(path, 'w', buffering=1)

    def record(self, sim_time: float, kind: str, **fields) -> None:
        if self._file is None:
            return
        event = {'t': round(float(sim_time), 6), 'kind': kind}
        event.update({k: _plain(v) for k, v in fields.items()})
        self._file.write(json.dumps(event, sort_keys=True) + '\n')

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def trajectory_digest(joint_names: list[str], positions: list[list[float]]) -> str:
    """A short hash of a trajectory's joint names and positions (per point, in the names'
    order) to the microradian: two runs that planned the same motion give the same digest."""
    h = hashlib.sha1(','.join(joint_names).encode())
    for point in positions:
        h.update(','.join(f'{q:.6f}' for q in point).encode())
    return h.hexdigest()[:12]


def _plain(value):
    if isinstance(value, float):
        return round(value, 9) if math.isfinite(value) else str(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def read_trace(path: str | Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def canonical(trace: list[dict]) -> list[dict]:
    """Events in time order, those of one simulated instant in a fixed order: two inputs that
    came while the world stood still (a placement and its trajectory) may reach the node in
    either order without changing anything."""
    return sorted(trace, key=lambda e: (round(float(e['t']), 6), json.dumps(e, sort_keys=True)))


def first_difference(a: list[dict], b: list[dict], time_tol: float = 1e-6) -> str:
    """'' when both traces hold the same events at the same simulated times, else the first
    that differs, described."""
    a, b = canonical(a), canonical(b)
    for n, (x, y) in enumerate(zip(a, b)):
        same_time = abs(float(x['t']) - float(y['t'])) <= time_tol
        rest_x = {k: v for k, v in x.items() if k != 't'}
        rest_y = {k: v for k, v in y.items() if k != 't'}
        if not same_time or rest_x != rest_y:
            return f'event {n}: {json.dumps(x, sort_keys=True)} vs {json.dumps(y, sort_keys=True)}'
    if len(a) != len(b):
        longer, which = (a, 'first') if len(a) > len(b) else (b, 'second')
        return (f'event {min(len(a), len(b))}: only the {which} run has '
                f'{json.dumps(longer[min(len(a), len(b))], sort_keys=True)}')
    return ''


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print('usage: python -m bpp_sim.input_trace TRACE_A TRACE_B  (cell_inputs.jsonl of two '
              'runs)', file=sys.stderr)
        return 2
    difference = first_difference(read_trace(args[0]), read_trace(args[1]))
    print(difference or 'identical: the same inputs at the same simulated times')
    return 1 if difference else 0


if __name__ == '__main__':
    sys.exit(main())
