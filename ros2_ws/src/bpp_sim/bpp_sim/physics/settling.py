"""Settling: step until every body rests, then say what became of each box.

A box ends `placed` (upright, inside), `toppled` (tilted past a threshold, inside) or `fallen`
(its centre left the container's footprint or it lies below the container floor). `displaced`
is a flag on top of `placed`: it rests, upright, further than a threshold from its plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bpp_sim.physics.containers import ContainerGeometry
from bpp_sim.physics.transforms import relative_tilts, tilt_angles
from bpp_sim.physics.world import World

PLACED, TOPPLED, FALLEN = 'placed', 'toppled', 'fallen'


@dataclass(frozen=True)
class SettleParams:
    linear_tolerance: float = 0.01   # m/s
    angular_tolerance: float = 0.05  # rad/s
    max_time: float = 3.0            # s of simulated time before giving up
    min_time: float = 0.05           # s: a released box must at least start to fall
    check_every: int = 6             # steps between velocity checks (queries cost too)

    def __post_init__(self) -> None:
        if self.max_time <= 0 or self.check_every < 1:
            raise ValueError('settle max_time must be > 0 and check_every >= 1')


@dataclass(frozen=True)
class SettleReport:
    settled: bool
    steps: int
    sim_time: float
    max_linear_speed: float
    max_angular_speed: float


def settle(world: World, bodies: list[int], params: SettleParams | None = None) -> SettleReport:
    """Step the world until all `bodies` are below the velocity thresholds or time runs out."""
    params = params or SettleParams()
    dt = world.params.time_step
    max_steps = max(1, int(round(params.max_time / dt)))
    min_steps = int(round(params.min_time / dt))
    steps, lin_max, ang_max = 0, 0.0, 0.0
    while steps < max_steps:
        n = min(params.check_every, max_steps - steps)
        world.step(n)
        steps += n
        if not bodies:
            return SettleReport(True, steps, steps * dt, 0.0, 0.0)
        lin, ang = world.velocities(bodies)
        lin_max = float(np.linalg.norm(lin, axis=1).max())
        ang_max = float(np.linalg.norm(ang, axis=1).max())
        still = lin_max < params.linear_tolerance and ang_max < params.angular_tolerance
        if still and steps >= min_steps:
            return SettleReport(True, steps, steps * dt, lin_max, ang_max)
    return SettleReport(False, steps, steps * dt, lin_max, ang_max)


@dataclass(frozen=True)
class OutcomeParams:
    tilt_threshold: float = np.deg2rad(15.0)  # rad: more than this off upright is toppled
    displacement_threshold: float = 0.02      # m between planned and settled centre


def classify(geom: ContainerGeometry, centres_container: np.ndarray, quats: np.ndarray,
             planned_centres: np.ndarray, planned_quats: np.ndarray | None = None,
             params: OutcomeParams | None = None, leans: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Status per box (`placed`/`toppled`/`fallen`), displaced flag, tilt (rad), displacement (m).

    Centres are box centres in the container frame, shape (N, 3). Tilt is measured from the
    planned orientation (upright when planned_quats is None). leans (N, 2): the planned slide
    (m, x and y) of each box from its planned centre toward a wall or neighbour; a box may end
    anywhere between no slide and the whole of it (the face stops it where it is), so only
    what it moved beyond that counts as its displacement.
    """
    params = params or OutcomeParams()
    centres = np.atleast_2d(centres_container)
    if not len(centres):
        tilt = np.zeros(0)
    elif planned_quats is None:
        tilt = tilt_angles(quats)
    else:
        tilt = relative_tilts(quats, planned_quats)
    offset = centres - np.atleast_2d(planned_centres)
    if leans is not None and len(centres):
        lean = np.atleast_2d(np.asarray(leans, dtype=float))
        lo, hi = np.minimum(lean, 0.0), np.maximum(lean, 0.0)
        offset = offset.copy()
        offset[:, :2] -= np.clip(offset[:, :2], lo, hi)   # what lies beyond the planned slide
    displacement = np.linalg.norm(offset, axis=1)
    inside = geom.inside(centres, margin=0.0) if len(centres) else np.zeros(0, bool)
    status = np.where(~inside, FALLEN, np.where(tilt > params.tilt_threshold, TOPPLED, PLACED))
    displaced = (status == PLACED) & (displacement > params.displacement_threshold)
    return status.astype(object), displaced, tilt, displacement
