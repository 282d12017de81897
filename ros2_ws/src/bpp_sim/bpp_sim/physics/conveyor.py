"""The conveyor: a belt that carries parcels to the pick station, where the next one waits.

The belt runs along world -x towards the pick station (bpp_arm.layout's default: base
(0.95, 0, -0.10), i.e. world (0.95, 0.2, 0.77)). Parcels on it are moved kinematically at the
belt speed until they reach the station or the parcel ahead of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from bpp_sim.physics.parcels import ParcelSpec, spawn_parcel
from bpp_sim.physics.world import World


@dataclass(frozen=True)
class ConveyorParams:
    pick_station: tuple[float, float, float] = (0.95, 0.2, 0.77)  # belt surface, world (m)
    length: float = 2.5    # m of belt upstream of the station
    width: float = 0.6
    speed: float = 0.3     # m/s
    interval: float = 4.0  # s between arrivals at the belt's start
    gap: float = 0.05      # m kept between parcels queued on the belt

    def __post_init__(self) -> None:
        if self.speed <= 0 or self.length <= 0 or self.width <= 0 or self.interval <= 0:
            raise ValueError('conveyor speed, length, width and interval must be > 0')


class Conveyor:
    def __init__(self, world: World, params: ConveyorParams | None = None) -> None:
        self.world = world
        self.params = params or ConveyorParams()
        p, c = self.params, world.client
        station = np.asarray(p.pick_station, dtype=float)
        half = [p.length / 2 + 0.15, p.width / 2, 0.02]
        centre = station + np.array([p.length / 2 - 0.15, 0.0, -0.02])
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half,
                                   rgbaColor=[0.15, 0.15, 0.15, 1.0], physicsClientId=c)
        self.belt = pb.createMultiBody(0.0, col, vis, basePosition=list(centre),
                                       physicsClientId=c)
        frame_h = (station[2] - 0.04) / 2
        legs = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[p.length / 2, 0.03, frame_h],
                                    rgbaColor=[0.4, 0.4, 0.4, 1.0], physicsClientId=c)
        pb.createMultiBody(0.0, -1, legs, basePosition=[centre[0], centre[1], frame_h],
                           physicsClientId=c)
        self.station = station
        self.queue: list[tuple[int, ParcelSpec]] = []  # on the belt, first = nearest station
        self.pending: list[ParcelSpec] = []  # fed, not on the belt yet (one per interval)
        self.clock = 0.0
        self._next_arrival = 0.0

    def feed(self, specs: list[ParcelSpec]) -> None:
        """Parcels to put on the belt's start, one every `interval` seconds of belt time."""
        self.pending.extend(specs)

    def spawn(self, spec: ParcelSpec) -> int:
        """Put a parcel on the belt's start; it travels to the station."""
        start = self.station + np.array([self.params.length, 0.0, spec.size[2] / 2 + 0.002])
        body = spawn_parcel(self.world, spec, start)
        self.queue.append((body, spec))
        return body

    def spawn_at_station(self, spec: ParcelSpec) -> int:
        """Put a parcel straight at the pick station (skipping the ride)."""
        pos = self.station + np.array([0.0, 0.0, spec.size[2] / 2 + 0.002])
        body = spawn_parcel(self.world, spec, pos)
        self.queue.insert(0, (body, spec))
        return body

    def advance(self, dt: float) -> list[int]:
        """Move queued parcels toward the station by speed * dt (kinematic belt): the first
        stops with its centre over the station, the others queue behind it with a gap. A fed
        parcel enters at the belt's start when its interval is up and the start is clear;
        returns the bodies that entered."""
        c = self.world.client
        self.clock += dt
        entered = []
        if self.pending and self.clock >= self._next_arrival and self._start_clear(
                self.pending[0]):
            entered.append(self.spawn(self.pending.pop(0)))
            self._next_arrival = self.clock + self.params.interval
        stop = self.station[0]  # where the next parcel's centre may come to at most
        for n, (body, spec) in enumerate(self.queue):
            pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=c)
            if n > 0:
                stop += spec.size[0] / 2
            x = max(stop, pos[0] - self.params.speed * dt)
            pb.resetBasePositionAndOrientation(body, [x, pos[1], pos[2]], quat,
                                               physicsClientId=c)
            pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
            stop = x + spec.size[0] / 2 + self.params.gap
        return entered

    def _start_clear(self, spec: ParcelSpec) -> bool:
        if not self.queue:
            return True
        body, last = self.queue[-1]
        pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=self.world.client)
        start = self.station[0] + self.params.length
        return pos[0] + last.size[0] / 2 + self.params.gap <= start - spec.size[0] / 2

    def at_station(self) -> int | None:
        """The body waiting at the pick station, if one has arrived."""
        if not self.queue:
            return None
        body, _ = self.queue[0]
        pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=self.world.client)
        return body if abs(pos[0] - self.station[0]) < 1e-6 else None

    def take(self, body: int) -> None:
        """The parcel left the belt (picked): it is no longer moved."""
        self.queue = [(b, s) for b, s in self.queue if b != body]
