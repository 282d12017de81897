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
