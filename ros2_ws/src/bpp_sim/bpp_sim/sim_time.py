"""Simulated time for the cell: the time modes, how far the world may advance, and where it
waits for the arm node.

The simulated cell owns the clock (as Gazebo, Isaac Sim and CARLA do): it publishes `/clock`
and every node of the graph runs with `use_sim_time`. A slow machine then makes a run take
longer and changes nothing else, because nothing in the graph measures the wall clock except
watchdogs that ask whether a process is alive.

Three modes:
- scaled (a number): the world is paced to `scale` simulated seconds per wall second;
- max: as fast as the CPU allows;
- sync: as max, and the world does not advance while it waits for the graph: a decision, a
  goal, the next parcel (CARLA's synchronous mode, Gazebo's lockstep). Two runs with the same
  seeds then give the same outcome for every parcel.

In every mode the world stops at the trajectory's barriers until the arm node has seen the
joint state there (see bpp_arm.timing.barrier_times).

No ROS here: the cell node feeds these and acts on what they say.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from bpp_arm.timing import barrier_times  # noqa: F401  (the cell's barriers)

MODES = ('scaled', 'max', 'sync')


@dataclass(frozen=True)
class TimeMode:
    kind: str = 'sync'
    scale: float = 1.0   # simulated seconds per wall second (scaled only)

    def __post_init__(self) -> None:
        if self.kind not in MODES:
            raise ValueError(f'unknown time mode {self.kind!r}: a number (simulated seconds '
                             f'per wall second), max or sync')
        if self.kind == 'scaled' and not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f'time scale must be a number > 0, got {self.scale}')

    @classmethod
    def parse(cls, text: str | float) -> 'TimeMode':
        """'sync', 'max' or a number such as '1.0' (real time) or '2' (twice as fast)."""
        value = str(text).strip().lower()
        if value in ('sync', 'max'):
            return cls(value)
        try:
            scale = float(value)
        except ValueError:
            raise ValueError(f'time scale {text!r}: give a number of simulated seconds per '
                             f'wall second (1.0 is real time), max or sync') from None
        return cls('scaled', scale)

    def __str__(self) -> str:
        return f'{self.scale:g}' if self.kind == 'scaled' else self.kind

    @property
    def free_running(self) -> bool:
        """True when the world is stepped as fast as the CPU allows (max and sync)."""
        return self.kind != 'scaled'


class Pacer:
    """How far the world may advance in a tick.

    Scaled mode follows the wall clock from an anchor; after the world has waited (a barrier,
    a hold) or fallen far behind, the anchor moves, so the world does not sprint to catch up.
    """

    def __init__(self, mode: TimeMode, sim_now: float, wall_now: float,
                 max_lag: float = 0.25) -> None:
        self.mode = mode
        self.max_lag = max_lag
        self.anchor(sim_now, wall_now)

    def anchor(self, sim_now: float, wall_now: float) -> None:
        self.sim0, self.wall0 = sim_now, wall_now

    def due(self, sim_now: float, wall_now: float) -> float:
        """Simulated time the world may reach now (inf when free running)."""
        if self.mode.free_running:
            return math.inf
        target = self.sim0 + (wall_now - self.wall0) * self.mode.scale
        if target - sim_now > self.max_lag:   # a slow machine: fall behind, do not sprint
            self.anchor(sim_now, wall_now)
            target = sim_now + self.max_lag
        return target


class Barriers:
    """The pending barriers of the current trajectory (simulated times)."""

    def __init__(self, times: np.ndarray | list[float] = ()) -> None:
        self.times = sorted(float(x) for x in times)

    def next(self) -> float | None:
        return self.times[0] if self.times else None

    def blocking(self, sim_now: float, acked: float, eps: float = 1e-6) -> float | None:
        """The barrier the world stands at and may not pass yet (None: free to step). A
        barrier is passed once the arm node has acknowledged a joint state stamped at or after
        it (`acked`)."""
        while self.times and sim_now >= self.times[0] + eps:
            if acked >= self.times[0]:
                self.times.pop(0)
                continue
            return self.times[0]
        return None


def world_moving(riding: bool, settling: bool, trajectory_active: bool) -> bool:
    """Something in the cell is in motion: a parcel on the belt, a released parcel settling,
    or the arm following a trajectory. In sync mode the world advances only then; otherwise
    it waits for the graph (a spawn, a trajectory) and the next input starts at the same
    simulated instant whatever the machine's load."""
    return riding or settling or trajectory_active


def realtime_factor(sim_s: float, wall_s: float) -> float | None:
    return sim_s / wall_s if wall_s > 0 else None
