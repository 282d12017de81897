"""Small rigid-transform helpers on numpy arrays (quaternions are xyzw, as PyBullet's)."""

from __future__ import annotations

import numpy as np


def quat_from_yaw(yaw: float) -> np.ndarray:
    """Quaternion xyzw of a rotation by yaw (rad) about z."""
    return np.array([0.0, 0.0, np.sin(yaw / 2.0), np.cos(yaw / 2.0)])


def rotation_matrices(quats_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4) xyzw."""
    q = np.atleast_2d(np.asarray(quats_xyzw, dtype=float))
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def tilt_angles(quats_xyzw: np.ndarray) -> np.ndarray:
    """Angle (rad) between each body's own z axis and the world z axis, shape (N,)."""
    r = rotation_matrices(quats_xyzw)
    return np.arccos(np.clip(r[:, 2, 2], -1.0, 1.0))


def yaw_angles(quats_xyzw: np.ndarray) -> np.ndarray:
    """Heading (rad) of each body's own x axis projected on the floor, shape (N,)."""
    r = rotation_matrices(quats_xyzw)
    return np.arctan2(r[:, 1, 0], r[:, 0, 0])


def world_extents(sizes: np.ndarray, quats_xyzw: np.ndarray) -> np.ndarray:
    """Axis-aligned extents (N, 3) of boxes with full sizes (N, 3) at the given orientations."""
    r = np.abs(rotation_matrices(quats_xyzw))
    return np.einsum('nij,nj->ni', r, np.atleast_2d(sizes))


def look_at_rotation(forward: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Rotation whose columns are an optical frame (x right, y down, z forward) in the world."""
    z = np.asarray(forward, dtype=float)
    z = z / np.linalg.norm(z)
    y = np.asarray(down, dtype=float)
    y = y - z * np.dot(y, z)
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Quaternion xyzw of a 3x3 rotation matrix (Shepperd's method, stable for all angles)."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = s / 4
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def permutation_rotation(perm: tuple[int, int, int]) -> np.ndarray:
    """A proper rotation taking the box's own axis perm[k] onto container axis k (the packing
    core's orientation permutations); a mirrored result has its last column negated (a box is
    symmetric, so that is the same placement)."""
    r = np.zeros((3, 3))
    for k, axis in enumerate(perm):
        r[k, axis] = 1.0
    if np.linalg.det(r) < 0:
        r[:, perm[2]] *= -1.0
    return r


def relative_tilts(quats_xyzw: np.ndarray, planned_xyzw: np.ndarray) -> np.ndarray:
    """Angle (rad) by which each box's planned-vertical axis now leans off the world z axis."""
    r = rotation_matrices(quats_xyzw)
    p = rotation_matrices(planned_xyzw)
    # The box axis that was planned vertical is p^T e_z; where it points now is r p^T e_z.
    up_now = np.einsum('nij,nj->ni', r, p[:, 2, :])
    return np.arccos(np.clip(up_now[:, 2], -1.0, 1.0))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions xyzw (broadcast over leading axes): the rotation
    b, then a."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)
