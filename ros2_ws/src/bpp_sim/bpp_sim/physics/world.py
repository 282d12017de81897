"""The PyBullet world: one physics client with gravity, a floor and batched body queries.

Every other physics module talks to PyBullet through a `World`, so one process can hold several
independent worlds (each its own client id) and tests never share state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb


@dataclass(frozen=True)
class PhysicsParams:
    """Simulation settings. The defaults are the cheapest that keep 40-box stacks stable."""

    time_step: float = 1.0 / 240.0
    # Bullet's default is 50; boxes resting on boxes stay put with far fewer.
    solver_iterations: int = 10
    # ... while the arm holds a parcel: the cup's constraint on the end of the arm's chain
    # needs more. With 10, a 9 kg parcel swung up to 57 mm off its grasp in the transfer and
    # 22 mm in the descend (it brushed neighbours planned 2 cm away); with 100, 3.8 mm.
    held_solver_iterations: int = 100
    gravity: float = 9.81
    floor_friction: float = 0.6
    # Let resting bodies sleep: a settled stack then costs almost nothing per step.
    sleeping: bool = True
    # Bullet's two-direction (pyramid) friction instead of the friction cone, and contacts
    # kept only within 5 mm: with 40 touching boxes (one simulation island) they cut the cost
    # of a step by ~40% (measured 3.9 -> 2.3 ms) with no change in how boxes settle.
    cone_friction: bool = False
    contact_breaking_threshold: float = 0.005

    def __post_init__(self) -> None:
        if not 0.0 < self.time_step <= 0.05:
            raise ValueError(f'time_step must be in (0, 0.05] s, got {self.time_step}')
        if self.solver_iterations < 1 or self.held_solver_iterations < 1:
            raise ValueError(f'solver_iterations and held_solver_iterations must be >= 1, got '
                             f'{self.solver_iterations}, {self.held_solver_iterations}')


class World:
    """One PyBullet client (DIRECT by default) with a floor plane at z = 0."""

    def __init__(self, params: PhysicsParams | None = None, gui: bool = False,
                 floor_visual: bool = True) -> None:
        self.params = params or PhysicsParams()
        self.gui = gui
        # TinyRenderer's cost grows with the pixels each triangle covers: a floor drawn under
        # a depth camera costs more than everything else in view, and the camera only needs
        # the container. Pictures want it.
        self.floor_visual = floor_visual
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise RuntimeError('could not connect to PyBullet' + (' (GUI)' if gui else ''))
        self.sim_time = 0.0
        self.steps = 0
        self._build()

    def set_holding(self, holding: bool) -> None:
        """Solver iterations for a world where the arm holds a parcel (or not)."""
        n = self.params.held_solver_iterations if holding else self.params.solver_iterations
        pb.setPhysicsEngineParameter(numSolverIterations=n, physicsClientId=self.client)

    def _build(self) -> None:
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0.0, 0.0, -self.params.gravity, physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=self.params.time_step,
                                     numSolverIterations=self.params.solver_iterations,
                                     deterministicOverlappingPairs=1,
                                     enableConeFriction=int(self.params.cone_friction),
                                     contactBreakingThreshold=(
                                         self.params.contact_breaking_threshold),
                                     physicsClientId=c)
        if self.gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=c)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        # A body without a visual shape is drawn from its collision shape: the infinite plane
        # then costs TinyRenderer more than the whole scene. A speck out of sight stands in.
        plane_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[1e-4] * 3,
                                         visualFramePosition=[0, 0, -1.0], physicsClientId=c)
        if self.floor_visual:
            plane_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[3.0, 3.0, 0.001],
                                             visualFramePosition=[0, 0, -0.003],
                                             rgbaColor=[0.55, 0.55, 0.52, 1.0],
                                             physicsClientId=c)
        self.floor = pb.createMultiBody(0.0, plane, plane_vis, physicsClientId=c)
        pb.changeDynamics(self.floor, -1, lateralFriction=self.params.floor_friction,
                          physicsClientId=c)
        self.sim_time = 0.0
        self.steps = 0

    def reset(self) -> None:
        """Remove every body and start again from the empty floor."""
        self._build()

    def close(self) -> None:
        if self.client >= 0 and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = -1

    def __enter__(self) -> 'World':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may already be gone
            pass

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.client)
        self.steps += n
        self.sim_time += n * self.params.time_step

    def remove(self, body: int) -> None:
        pb.removeBody(body, physicsClientId=self.client)

    def poses(self, bodies: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Base positions (N, 3) and quaternions xyzw (N, 4) of the given bodies."""
        pos = np.zeros((len(bodies), 3))
        quat = np.zeros((len(bodies), 4))
        for i, b in enumerate(bodies):
            p, q = pb.getBasePositionAndOrientation(b, physicsClientId=self.client)
            pos[i] = p
            quat[i] = q
        return pos, quat

    def velocities(self, bodies: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Linear (N, 3) and angular (N, 3) base velocities of the given bodies."""
        lin = np.zeros((len(bodies), 3))
        ang = np.zeros((len(bodies), 3))
        for i, b in enumerate(bodies):
            v, w = pb.getBaseVelocity(b, physicsClientId=self.client)
            lin[i] = v
            ang[i] = w
        return lin, ang

    def set_pose(self, body: int, position: np.ndarray, quat_xyzw: np.ndarray) -> None:
        pb.resetBasePositionAndOrientation(body, list(map(float, position)),
                                           list(map(float, quat_xyzw)),
                                           physicsClientId=self.client)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
