"""UR10 / UR10e kinematics from the DH parameters: forward, closed-form inverse (8 solutions).

Poses are 4x4 homogeneous transforms of `tool0` (the flange frame of the real driver) in the
UR `base` frame, the DH base: z up along the shoulder pan axis, and turned by pi about z from
the URDF's `base_link` (so a point (x, y, z) in `base` is (-x, -y, z) in `base_link`).

The inverse follows Hawkins, "Analytic inverse kinematics for the Universal Robots UR-5/UR-10
arms" (2013): shoulder pan from the wrist centre, wrist 2 from the tool position, wrist 3 from
the orientation, then the planar shoulder-elbow-wrist-1 triangle.

This module also holds the constants of the arms (joint names in driver order, DH, limits), so
every other module imports them from here.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

# Joint names in the order of the Universal Robots ROS 2 driver (a prefix may be prepended).
JOINT_NAMES: tuple[str, ...] = (
    'shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
    'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint',
)

TWO_PI = 2.0 * math.pi
# anchors.md: position +-2 pi on every joint but the elbow (+-pi).
POSITION_LOWER = np.array([-TWO_PI, -TWO_PI, -math.pi, -TWO_PI, -TWO_PI, -TWO_PI])
POSITION_UPPER = -POSITION_LOWER
# anchors.md: 2.094 rad/s for shoulder pan and lift, 3.142 rad/s for the elbow and wrists.
VELOCITY_LIMITS = np.array([2.094, 2.094, 3.142, 3.142, 3.142, 3.142])
# No published acceleration / jerk limits: MoveIt's UR config uses 5 rad/s^2, its default jerk
# is 1000 rad/s^3.
ACCELERATION_LIMIT = 5.0
JERK_LIMIT = 1000.0

# Tool pointing straight down, the elbow up, the wrist over the base's +x side: the start and
# end of every pick-and-place.
HOME = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])

# base_link <- base: pi about z (the URDF's base_link-base_fixed_joint).
T_BASE_LINK_BASE = np.array([[-1.0, 0.0, 0.0, 0.0],
                             [0.0, -1.0, 0.0, 0.0],
                             [0.0, 0.0, 1.0, 0.0],
                             [0.0, 0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class URParams:
    """DH parameters (m) and limits of one UR arm."""

    name: str
    d1: float
    a2: float
    a3: float
    d4: float
    d5: float
    d6: float
    position_lower: tuple[float, ...] = tuple(POSITION_LOWER)
    position_upper: tuple[float, ...] = tuple(POSITION_UPPER)
    velocity_limits: tuple[float, ...] = tuple(VELOCITY_LIMITS)
    acceleration_limit: float = ACCELERATION_LIMIT
    jerk_limit: float = JERK_LIMIT

    @property
    def reach(self) -> float:
        """Distance from the shoulder to the wrist centre, fully stretched (m)."""
        return abs(self.a2) + abs(self.a3)

    def joint_names(self, prefix: str = '') -> list[str]:
        return [prefix + n for n in JOINT_NAMES]

    def lower(self) -> np.ndarray:
        return np.asarray(self.position_lower, dtype=float)

    def upper(self) -> np.ndarray:
        return np.asarray(self.position_upper, dtype=float)


# anchors.md (the Universal Robots DH tables).
UR10 = URParams('ur10', d1=0.1273, a2=-0.612, a3=-0.5723, d4=0.163941, d5=0.1157, d6=0.0922)
UR10E = URParams('ur10e', d1=0.1807, a2=-0.6127, a3=-0.57155, d4=0.17415, d5=0.11985,
                 d6=0.11655)
ROBOTS: dict[str, URParams] = {'ur10': UR10, 'ur10e': UR10E}

_ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])


def robot_params(variant: str | URParams = 'ur10') -> URParams:
    """The parameter set by name (`ur10`, `ur10e`); a URParams passes through."""
    if isinstance(variant, URParams):
        return variant
    try:
        return ROBOTS[variant]
    except KeyError:
        raise ValueError(f'unknown robot variant {variant!r}; choose from '
                         f'{", ".join(ROBOTS)}') from None


def _dh(theta: np.ndarray, d, a, alpha) -> np.ndarray:
    """DH transforms Rz(theta) Tz(d) Tx(a) Rx(alpha) for an array of angles -> (..., 4, 4).
    d, a, alpha: one joint's (scalars), or every joint's (arrays along theta's last axis)."""
    ct, st = np.cos(theta), np.sin(theta)
    if np.ndim(alpha):
        ca = np.array([math.cos(v) for v in alpha])
        sa = np.array([math.sin(v) for v in alpha])
    else:
        ca, sa = math.cos(alpha), math.sin(alpha)
    t = np.zeros(theta.shape + (4, 4))
    t[..., 0, 0], t[..., 0, 1], t[..., 0, 2], t[..., 0, 3] = ct, -st * ca, st * sa, a * ct
    t[..., 1, 0], t[..., 1, 1], t[..., 1, 2], t[..., 1, 3] = st, ct * ca, -ct * sa, a * st
    t[..., 2, 1], t[..., 2, 2], t[..., 2, 3] = sa, ca, d
    t[..., 3, 3] = 1.0
    return t


def _rigid_inv(t: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4): (R^T, -R^T p), far cheaper than linalg.inv."""
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum('...ij,...j->...i', rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _dh_table(p: URParams) -> tuple[tuple[float, ...], tuple[float, ...]]:
    return (p.d1, 0.0, 0.0, p.d4, p.d5, p.d6), (0.0, p.a2, p.a3, 0.0, 0.0, 0.0)


def forward(q: np.ndarray, robot: str | URParams = 'ur10') -> np.ndarray:
    """tool0 in `base` for joint vectors q (..., 6) -> (..., 4, 4)."""
    return link_frames(q, robot)[..., 5, :, :]


def link_frames(q: np.ndarray, robot: str | URParams = 'ur10') -> np.ndarray:
    """The DH frame each joint moves, in `base`, for joint vectors q (..., 6) -> (..., 6, 4,
    4): frame i is rigid with the link after joint i (the last is tool0)."""
    p = robot_params(robot)
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise ValueError(f'joint vector must have 6 entries, got shape {q.shape}')
    d, a = (np.array(v) for v in _dh_table(p))
    t = _dh(q, d, a, _ALPHA)   # every joint's transform in one go
    frames = np.empty_like(t)
    frames[..., 0, :, :] = t[..., 0, :, :]
    for i in range(1, 6):
        frames[..., i, :, :] = frames[..., i - 1, :, :] @ t[..., i, :, :]
    return frames


def tool_down_pose(position: np.ndarray, yaw: float) -> np.ndarray:
    """tool0 pose pointing straight down (tool z = -base z) at a position, turned by yaw about z.

    At yaw 0 tool0's x axis is along base x.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    t = np.eye(4)
    # Columns: tool x = (c, s, 0), tool y = (s, -c, 0), tool z = (0, 0, -1): right-handed.
    t[:3, :3] = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    t[:3, 3] = np.asarray(position, dtype=float)
    return t


def _wrap(angle: np.ndarray | float) -> np.ndarray:
    """Into (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), TWO_PI)


def inverse_batch(poses: np.ndarray, robot: str | URParams = 'ur10',
                  wrist_3_default: float | np.ndarray = 0.0, tolerance: float = 1e-9,
                  branch: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """All 8 closed-form solutions for tool0 poses in `base` (N, 4, 4) -> (solutions (N, 8, 6)
    in (-pi, pi], valid (N, 8)). Branch k = 4 * shoulder + 2 * wrist + elbow is the same
    continuous branch for every pose; `branch` computes that one only (-> (N, 1, 6), (N, 1)).
    At the wrist singularity (wrist 2 at 0 or pi) wrist 3 is set to wrist_3_default (scalar or
    (N,)).
    """
    signs = np.array([1.0, -1.0])
    if branch is None:
        shoulder = wrist = elbow = signs
    elif 0 <= branch < 8:
        shoulder, wrist, elbow = (signs[[(branch >> bit) & 1]] for bit in (2, 1, 0))
    else:
        raise ValueError(f'branch must be in 0..7, got {branch}')
    p = robot_params(robot)
    t = np.asarray(poses, dtype=float)
    if t.ndim != 3 or t.shape[1:] != (4, 4):
        raise ValueError(f'poses must be (N, 4, 4) transforms, got shape {t.shape}')
    n = len(t)
    d, a = _dh_table(p)
    r, pos = t[:, :3, :3], t[:, :3, 3]
    # Shoulder pan: the wrist centre (frame 5 origin) lies d4 off the plane of the arm.
    p05 = pos - p.d6 * r[:, :, 2]
    radius = np.hypot(p05[:, 0], p05[:, 1])
    ok_radius = radius >= abs(p.d4) - tolerance
    phi = np.arccos(np.clip(abs(p.d4) / np.maximum(radius, 1e-300), -1.0, 1.0))
    psi = np.arctan2(p05[:, 1], p05[:, 0])
    q1 = psi[:, None] + shoulder * phi[:, None] + np.pi / 2             # (N, s)
    s1, c1 = np.sin(q1), np.cos(q1)
    c5 = (pos[:, 0, None] * s1 - pos[:, 1, None] * c1 - p.d4) / p.d6
    ok5 = ok_radius[:, None] & (np.abs(c5) <= 1.0 + tolerance)
    q5 = np.arccos(np.clip(c5, -1.0, 1.0))[:, :, None] * wrist                  # (N, s, w)
    # These are s5 * (sin, cos) of wrist 3 up to sign. Their size, not sin(q5) (which acos
    # inflates to ~1e-8 from rounding), tells whether the wrist is singular.
    y6 = (-r[:, 0, 1, None] * s1 + r[:, 1, 1, None] * c1)[:, :, None]
    x6 = (r[:, 0, 0, None] * s1 - r[:, 1, 0, None] * c1)[:, :, None]
    sign5 = np.where(q5 >= 0.0, 1.0, -1.0)
    default6 = np.broadcast_to(np.asarray(wrist_3_default, float), (n,))[:, None, None]
    # Within 1e-7 of the singularity the direction of (x6, y6) is rounding noise: taken as
    # singular (wrist 3 at its default), the pose is still met to ~1e-8 m; the noise angle
    # instead could throw the elbow off a fully stretched arm and lose every solution.
    q6 = np.where(np.hypot(x6, y6) < 1e-7, default6,
                  np.arctan2(y6 * sign5, x6 * sign5))
    q1b = np.broadcast_to(q1[:, :, None], q5.shape)
    # Frame 4 in frame 1: strip the shoulder pan and the wrist 2 / wrist 3 links.
    t01 = _dh(q1b, d[0], a[0], _ALPHA[0])
    t46 = _dh(q5, d[4], a[4], _ALPHA[4]) @ _dh(q6, d[5], a[5], _ALPHA[5])
    t14 = _rigid_inv(t01) @ t[:, None, None] @ _rigid_inv(t46)
    # Frame 1 is turned by alpha1 = pi/2, so the arm plane is its x-y plane.
    px, py = t14[..., 0, 3], t14[..., 1, 3]
    dist2 = px * px + py * py
    c3 = (dist2 - p.a2 ** 2 - p.a3 ** 2) / (2.0 * p.a2 * p.a3)
    ok3 = ok5[:, :, None] & (np.abs(c3) <= 1.0 + tolerance)
    q3 = np.arccos(np.clip(c3, -1.0, 1.0))[..., None] * elbow                # (N, s, w, e)
    sin_ratio = -p.a3 * np.sin(q3) / np.sqrt(np.maximum(dist2, 1e-300))[..., None]
    q2 = np.arctan2(-py, -px)[..., None] - np.arcsin(np.clip(sin_ratio, -1.0, 1.0))
    t13 = _dh(q2, d[1], a[1], _ALPHA[1]) @ _dh(q3, d[2], a[2], _ALPHA[2])
    t34 = _rigid_inv(t13) @ t14[:, :, :, None]
    q4 = np.arctan2(t34[..., 1, 0], t34[..., 0, 0])
    shape = q3.shape
    sols = np.stack([np.broadcast_to(q1[:, :, None, None], shape),
                     q2, q3, q4,
                     np.broadcast_to(q5[..., None], shape),
                     np.broadcast_to(q6[..., None], shape)], axis=-1)
    valid = np.broadcast_to(ok3[..., None], shape)
    k = shape[1] * shape[2] * shape[3]
    return _wrap(sols.reshape(n, k, 6)), valid.reshape(n, k).copy()


def inverse_all(pose: np.ndarray, robot: str | URParams = 'ur10',
                wrist_3_default: float = 0.0, tolerance: float = 1e-9) -> np.ndarray:
    """Every closed-form solution for one tool0 pose in `base` -> (k, 6), k in 0..8, angles in
    (-pi, pi]. At the wrist singularity wrist 3 is set to wrist_3_default.
    """
    t = np.asarray(pose, dtype=float)
    if t.shape != (4, 4):
        raise ValueError(f'pose must be a 4x4 transform, got shape {t.shape}')
    sols, valid = inverse_batch(t[None], robot, wrist_3_default, tolerance)
    return sols[0][valid[0]]


def nearest_within_limits(solutions: np.ndarray, q_ref: np.ndarray,
                          robot: str | URParams = 'ur10') -> np.ndarray | None:
    """The solution nearest q_ref (largest joint step smallest, then the sum) after moving each
    joint by whole turns to the equivalent angle closest to q_ref within the limits; None when
    no solution fits the limits.
    """
    p = robot_params(robot)
    sols = np.asarray(solutions, dtype=float).reshape(-1, 6)
    q_ref = np.asarray(q_ref, dtype=float).reshape(6)
    if len(sols) == 0:
        return None
    lower, upper = p.lower(), p.upper()
    # Candidates per joint: angle + k * 2 pi for k in -2..2, the closest to q_ref that fits.
    turns = np.arange(-2, 3)[:, None, None] * TWO_PI
    shifted = sols[None, :, :] + turns                       # (5, k, 6)
    fits = (shifted >= lower - 1e-12) & (shifted <= upper + 1e-12)
    dist = np.where(fits, np.abs(shifted - q_ref), np.inf)
    best = np.argmin(dist, axis=0)                           # (k, 6)
    chosen = np.take_along_axis(shifted, best[None], axis=0)[0]
    step = np.take_along_axis(dist, best[None], axis=0)[0]
    ok = np.all(np.isfinite(step), axis=1)
    if not ok.any():
        return None
    score = np.where(ok, step.max(axis=1) * 1e3 + step.sum(axis=1), np.inf)
    return chosen[int(np.argmin(score))]


def inverse_nearest(pose: np.ndarray, q_ref: np.ndarray,
                    robot: str | URParams = 'ur10') -> np.ndarray | None:
    """The IK solution for pose nearest q_ref within the limits, or None (unreachable)."""
    q_ref = np.asarray(q_ref, dtype=float)
    sols = inverse_all(pose, robot, wrist_3_default=float(_wrap(q_ref[5])))
    return nearest_within_limits(sols, q_ref, robot)


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error rad) between two 4x4 poses."""
    dp = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    rel = a[:3, :3].T @ b[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1.0) / 2.0)))
    return dp, angle
