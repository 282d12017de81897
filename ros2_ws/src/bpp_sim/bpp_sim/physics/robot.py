"""The UR10 on its pedestal with a suction tool on tool0, under joint position control.

Loaded from bpp_arm's URDF (example-robot-data's UR10, meshes resolved). Where it stands is
bpp_arm.layout's default cell: the UR `base` frame at world (0, 0.2, 0.87), yaw 0, so
`base_link` (the URDF's root) is turned by pi. Joints are addressed by name, never by index.
The servos are held to the UR10's torque and speed limits and take velocity feed-forward (the
UR's own joint servos are stiff; a lagging simulated arm would fail a tracking check). The
links collide with everything, as a real arm's do (bpp_arm's planner checks them before the
arm moves); ghost links (`collisions=False`) are for experiments only: they hide what a real
arm would hit. A held parcel always collides.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from bpp_arm.layout import (BASE_IN_WORLD, DEFAULT_TCP_OFFSET, PEDESTAL_GAP, PEDESTAL_RADIUS,
                            TOOL_RADIUS)
from bpp_sim.physics.transforms import rotation_matrices
from bpp_sim.physics.world import World

JOINT_NAMES = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
               'wrist_2_joint', 'wrist_3_joint')
# Joint torque limits (N m) of the UR10 (UR's technical specification, sizes 4/4/3/2/2/2).
MAX_TORQUE = np.array([330.0, 330.0, 150.0, 56.0, 56.0, 56.0])
# The UR `base` frame in the world: bpp_arm.layout's cell, where the planner puts it too.
BASE_POSITION = tuple(BASE_IN_WORLD[:3])
BASE_YAW = BASE_IN_WORLD[3]
# Suction cup face along tool0 z (m): the cell's tool.
TCP_OFFSET = DEFAULT_TCP_OFFSET
# Position and velocity gains of PyBullet's joint servos (stiff, like the UR's).
POSITION_GAIN = 0.6
VELOCITY_GAIN = 1.0


def ready_q(container_height: float | None = None) -> np.ndarray:
    """Where each cycle starts: bpp_arm.layout's ready pose over the pick station, the cup
    above the tallest parcel a container of this inner height takes (default: the cell's)."""
    from bpp_arm.layout import CellLayout
    layout = CellLayout()
    if container_height is not None:
        size = layout.container_size
        layout = CellLayout(container_size=(size[0], size[1], float(container_height)))
    return layout.ready_q()


class UR10Arm:
    def __init__(self, world: World, base_position: tuple[float, float, float] = BASE_POSITION,
                 base_yaw: float = BASE_YAW, tcp_offset: float = TCP_OFFSET,
                 variant: str = 'ur10', collisions: bool = True,
                 ready: np.ndarray | None = None) -> None:
        from bpp_arm.kinematics import robot_params
        from bpp_arm.urdf import TOOL_LINK, ur10_urdf_path
        self.world = world
        self.tcp_offset = tcp_offset
        self.base_position = np.asarray(base_position, dtype=float)
        c = world.client
        # base_link is base turned by pi about z. Where the URDF's root stands, for a mirror
        # of this arm (e.g. a depth-render process): urdf_path at base_position, base_quat.
        self.base_quat = np.asarray(pb.getQuaternionFromEuler([0.0, 0.0, base_yaw + np.pi]))
        # The suction tool is a link of the arm: it collides like the others.
        self.urdf_path = ur10_urdf_path(variant, tool=(tcp_offset, TOOL_RADIUS))
        self.body = pb.loadURDF(self.urdf_path, list(base_position), self.base_quat.tolist(),
                                useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                physicsClientId=c)
        names = {}
        links = {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=c)):
            info = pb.getJointInfo(self.body, j, physicsClientId=c)
            names[info[1].decode()] = j
            links[info[12].decode()] = j
        missing = [n for n in JOINT_NAMES if n not in names]
        if missing:
            raise RuntimeError(f'the UR10 URDF has no joint(s) {missing}')
        self.joints = [names[n] for n in JOINT_NAMES]
        self.tool0 = links['tool0']
        self.tool = links[TOOL_LINK]
        self.link_names = {i: n for n, i in links.items()}
        self.link_names[-1] = 'base_link'
        # The servos never exceed the joint speed limits (a PD catching up would).
        for j, limit in zip(self.joints, robot_params(variant).velocity_limits):
            pb.changeDynamics(self.body, j, maxJointVelocity=float(limit), physicsClientId=c)
        self.collisions = collisions
        if not collisions:
            for link in range(-1, pb.getNumJoints(self.body, physicsClientId=c)):
                pb.setCollisionFilterGroupMask(self.body, link, 0, 0, physicsClientId=c)
        self._pedestal(c)
        self.suction_constraint: int | None = None
        self.held: int | None = None
        self.released: int | None = None   # the parcel the cup let go last
        # Where it waits between cycles (and starts).
        self.ready = ready_q() if ready is None else np.asarray(ready, dtype=float)
        self.reset_joints(self.ready)

    def _pedestal(self, c: int) -> None:
        h = float(self.base_position[2])
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=PEDESTAL_RADIUS, height=h,
                                      physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=PEDESTAL_RADIUS, length=h,
                                   rgbaColor=[0.3, 0.3, 0.32, 1.0], physicsClientId=c)
        self.pedestal = pb.createMultiBody(0.0, col, vis, basePosition=[
            self.base_position[0], self.base_position[1], h / 2 - PEDESTAL_GAP],
            physicsClientId=c)

    def reset_joints(self, q: np.ndarray) -> None:
        for j, v in zip(self.joints, q):
            pb.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.world.client)
        self.set_joint_targets(q)

    def set_joint_targets(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Position control toward q (rad), with feed-forward velocities qd (rad/s; none: hold
        still there)."""
        qd = np.zeros(len(self.joints)) if qd is None else qd
        pb.setJointMotorControlArray(self.body, self.joints, pb.POSITION_CONTROL,
                                     targetPositions=[float(v) for v in q],
                                     targetVelocities=[float(v) for v in qd],
                                     forces=MAX_TORQUE.tolist(),
                                     positionGains=[POSITION_GAIN] * 6,
                                     velocityGains=[VELOCITY_GAIN] * 6,
                                     physicsClientId=self.world.client)

    def joint_states(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        """(names, positions, velocities) in JOINT_NAMES order."""
        states = pb.getJointStates(self.body, self.joints, physicsClientId=self.world.client)
        return (list(JOINT_NAMES), np.array([s[0] for s in states]),
                np.array([s[1] for s in states]))

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position of the suction cup face and tool0's rotation matrix."""
        state = pb.getLinkState(self.body, self.tool0, computeForwardKinematics=True,
                                physicsClientId=self.world.client)
        r = rotation_matrices(np.array(state[5]))[0]
        return np.asarray(state[4]) + self.tcp_offset * r[:, 2], r

    def contacts(self, names: dict[int, str] | None = None) -> list[str]:
        """What the arm's links touch now, as 'link k->name' (names: body -> name), for
        diagnostics."""
        names = names or {}
        return sorted({f'link {pt[3]}->{names.get(pt[2], f"body {pt[2]}")}'
                       for pt in pb.getContactPoints(bodyA=self.body,
                                                     physicsClientId=self.world.client)})

    def set_suction(self, on: bool, parcels: list[int], reach: float = 0.02) -> int | None:
        """Suction on: grasp the parcel whose top face is under the cup (the cup's axis within
        the face, the face within `reach` m of the cup along z) with a fixed constraint; off:
        release. Returns the held body (on) or the body let go (off), None if none."""
        c = self.world.client
        if not on:
            released = self.held
            # The cup still touches the top of the parcel it let go, by design, until it lifts.
            self.released = released if released is not None else self.released
            if self.suction_constraint is not None:
                pb.removeConstraint(self.suction_constraint, physicsClientId=c)
                self.world.set_holding(False)
                if self.collisions:
                    pb.setCollisionFilterPair(self.body, released, self.tool, -1, 1,
                                              physicsClientId=c)
            self.suction_constraint, self.held = None, None
            return released
        if self.held is not None:
            return self.held
        tcp, _ = self.tcp_pose()
        state = pb.getLinkState(self.body, self.tool0, computeForwardKinematics=True,
                                physicsClientId=c)
        for body in parcels:
            pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=c)
            half = np.asarray(pb.getCollisionShapeData(body, -1, physicsClientId=c)[0][3]) / 2
            # The cup in the parcel's own frame: over its top face, at the face's height.
            cup = rotation_matrices(np.asarray(quat))[0].T @ (tcp - np.asarray(pos))
            if np.all(np.abs(cup[:2]) <= half[:2]) and abs(cup[2] - half[2]) <= reach:
                inv_p, inv_q = pb.invertTransform(state[4], state[5])
                rel_p, rel_q = pb.multiplyTransforms(inv_p, inv_q, pos, quat)
                self.suction_constraint = pb.createConstraint(
                    self.body, self.tool0, body, -1, pb.JOINT_FIXED, [0, 0, 0], rel_p, [0, 0, 0],
                    parentFrameOrientation=rel_q, physicsClientId=c)
                pb.changeConstraint(self.suction_constraint, maxForce=2000.0,
                                    physicsClientId=c)
                self.world.set_holding(True)   # a stiff grip: World.held_solver_iterations
                # The cup holds it by its top face: no contact between the two.
                pb.setCollisionFilterPair(self.body, body, self.tool, -1, 0,
                                          physicsClientId=c)
                self.held = body
                return body
        return None


def collision_visual_urdf(path: str) -> str:
    """The URDF without its visual meshes, written beside it: PyBullet then draws the collision
    meshes, which halves a depth camera's render time and still shows the arm to the camera."""
    import os
    import re
    from pathlib import Path

    out = Path(path).with_name(Path(path).stem + '_collision_visual.urdf')
    if not out.exists():
        text = re.sub(r'<visual>.*?</visual>', '', Path(path).read_text(), flags=re.S)
        tmp = out.with_suffix(f'.{os.getpid()}.tmp')
        tmp.write_text(text)
        tmp.replace(out)
    return str(out)
