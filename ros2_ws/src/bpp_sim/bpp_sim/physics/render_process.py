"""The depth cameras of an arm-mode cell, rendered in a process of their own.

A render costs tens of milliseconds (TinyRenderer, 320 x 240): in a second process that mirrors
the cell's world from a snapshot (parcel poses, arm joints) it never stalls the stepping loop.
The arm is drawn from its collision meshes, the shapes the camera must see. No ROS here: the
cell node asks for images and publishes them.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np


def _render_worker(conn, cell_config, urdf: str, arm_base: tuple[list, list],
                   seed: int) -> None:
    """The depth cameras in a process of their own: a mirror of the cell's world (containers,
    parcels, the arm) posed from each snapshot, so a render never stalls the control loop."""
    import pybullet as pb

    from bpp_sim.physics.cell import Cell
    from bpp_sim.physics.parcels import ParcelSpec, spawn_parcel

    # Containers and cameras only: the arm is drawn from its collision meshes (see
    # robot.collision_visual_urdf), the conveyor is out of the cameras' view.
    cell = Cell(replace(cell_config, with_arm=False))
    c = cell.world.client
    arm = pb.loadURDF(urdf, *arm_base, useFixedBase=True, physicsClientId=c)
    joints = {pb.getJointInfo(arm, j, physicsClientId=c)[1].decode(): j
              for j in range(pb.getNumJoints(arm, physicsClientId=c))}
    bodies: dict[str, int] = {}
    while True:
        request = conn.recv()
        if request is None:
            break
        parcels, arm_q, noise_key = request
        # Each image's noise from the seed and its stamp: the same image for the same scene
        # at the same simulated instant, whatever was rendered (or skipped) before it.
        rng = np.random.default_rng([seed, noise_key])
        for box_id in set(bodies) - set(parcels):
            pb.removeBody(bodies.pop(box_id), physicsClientId=c)
        for box_id, (size, pos, quat) in parcels.items():
            if box_id not in bodies:
                spec = ParcelSpec.from_size(box_id, size, 1.0)
                bodies[box_id] = spawn_parcel(cell.world, spec, pos, quat)
            pb.resetBasePositionAndOrientation(bodies[box_id], pos, quat, physicsClientId=c)
        for name, q in arm_q.items():
            pb.resetJointState(arm, joints[name], q, physicsClientId=c)
        images = [cell.render_depth(k, rng=rng)[0] for k in range(len(cell.containers))]
        conn.send(images)
    cell.close()


class DepthRenderer:
    """Asks the render process for the depth images of snapshots (in order); picks them up
    when ready."""

    def __init__(self, cell, seed: int) -> None:
        import multiprocessing as mp

        from bpp_sim.physics.robot import collision_visual_urdf

        self.cell = cell
        arm = cell.arm
        ctx = mp.get_context('spawn')  # no fork of a process that runs DDS threads
        self.conn, child = ctx.Pipe()
        base = ([float(v) for v in arm.base_position], [float(v) for v in arm.base_quat])
        self.process = ctx.Process(
            target=_render_worker, daemon=True,
            args=(child, cell.config, collision_visual_urdf(arm.urdf_path), base, seed))
        self.process.start()
        self.pending: list[tuple[object, bool]] = []   # (stamp, decision) being rendered

    def busy(self) -> bool:
        return bool(self.pending)

    def request(self, stamp: object, noise_key: int, decision: bool = False) -> None:
        """Snapshot the world now; its images come back from poll() with `stamp` (kept as
        given). The images' noise is drawn from the seed and noise_key (the stamp in ns): the
        same scene at the same instant gives the same image."""
        ids, pos, quat = self.cell.box_poses(conveyor=True)
        parcels = {i: (tuple(self.cell.spec(i).size), pos[n].tolist(), quat[n].tolist())
                   for n, i in enumerate(ids)}
        names, q, _ = self.cell.joint_states()
        self.conn.send((parcels, dict(zip(names, q.tolist())), int(noise_key)))
        self.pending.append((stamp, decision))

    def poll(self):
        """(stamp, [depth per container], decision) of the oldest pending render once done,
        else None."""
        if not self.pending:
            return None
        if not self.process.is_alive():
            raise RuntimeError(f'the depth render process died (exit code '
                               f'{self.process.exitcode})')
        if not self.conn.poll():
            return None
        images = self.conn.recv()
        stamp, decision = self.pending.pop(0)
        return stamp, images, decision

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=3.0)
        if self.process.is_alive():
            self.process.terminate()
