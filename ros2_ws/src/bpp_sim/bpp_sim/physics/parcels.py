"""Parcels: boxes with metric sizes, mass, friction, restitution and a colour for pictures."""

from __future__ import annotations

import colorsys
import zlib
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from bpp_sim.physics.world import World

# Corrugated board parcels average roughly 100-200 kg/m^3 when filled.
DEFAULT_DENSITY = 150.0


@dataclass(frozen=True)
class ParcelSpec:
    """One box as the physics sees it: full extents along its own axes (m), mass (kg)."""

    id: str
    size: tuple[float, float, float]
    mass: float
    friction: float = 0.5
    restitution: float = 0.0
    rgba: tuple[float, float, float, float] = (0.8, 0.6, 0.35, 1.0)

    def __post_init__(self) -> None:
        if len(self.size) != 3 or not all(s > 0 for s in self.size):
            raise ValueError(f'parcel {self.id!r}: size must be three positive metres, '
                             f'got {self.size}')
        if not self.mass > 0:
            raise ValueError(f'parcel {self.id!r}: mass must be > 0 kg, got {self.mass}')
        if not 0.0 <= self.restitution <= 1.0:
            raise ValueError(f'parcel {self.id!r}: restitution must be in [0, 1], '
                             f'got {self.restitution}')
        if self.friction < 0:
            raise ValueError(f'parcel {self.id!r}: friction must be >= 0, got {self.friction}')

    @classmethod
    def from_size(cls, box_id: str, size: tuple[float, float, float],
                  mass: float | None = None, density: float = DEFAULT_DENSITY,
                  **kw: float) -> 'ParcelSpec':
        """A parcel whose mass is given or, when unknown (None or 0), size times density."""
        size = tuple(float(s) for s in size)
        if mass is None or mass <= 0:
            mass = density * size[0] * size[1] * size[2]
        return cls(id=str(box_id), size=size, mass=float(mass),
                   rgba=kw.pop('rgba', colour_for(box_id)), **kw)


def colour_for(box_id: object) -> tuple[float, float, float, float]:
    """A stable, well-spread colour per id (golden-ratio hue steps), for pictures."""
    # crc32, not hash(): str hashes are salted per process and pictures must be repeatable.
    h = (zlib.crc32(str(box_id).encode()) % 997) * 0.618033988749895 % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, 0.55, 0.9)
    return (r, g, b, 1.0)


def spawn_parcel(world: World, spec: ParcelSpec, position: np.ndarray,
                 quat_xyzw: np.ndarray = (0.0, 0.0, 0.0, 1.0)) -> int:
    """Create the parcel's rigid body at a world pose; returns the PyBullet body id."""
    c = world.client
    half = [s / 2 for s in spec.size]
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=list(spec.rgba),
                               physicsClientId=c)
    body = pb.createMultiBody(spec.mass, col, vis, basePosition=list(map(float, position)),
                              baseOrientation=list(map(float, quat_xyzw)), physicsClientId=c)
    kwargs = dict(lateralFriction=spec.friction, restitution=spec.restitution,
                  physicsClientId=c)
    if world.params.sleeping:
        kwargs['activationState'] = pb.ACTIVATION_STATE_ENABLE_SLEEPING
    pb.changeDynamics(body, -1, **kwargs)
    return body
