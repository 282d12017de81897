"""A top-down depth camera: headless rendering, metric depth, CameraInfo k/p, noise, dropout.

The depth image is `32FC1`-shaped (float32 metres along the optical axis, NaN where invalid);
`camera_info()` is a plain dict with the fields of sensor_msgs/CameraInfo (the ROS node builds
the message). The optical frame is REP 103's `*_optical_frame`: z forward, x right, y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from bpp_sim.physics.transforms import look_at_rotation
from bpp_sim.physics.world import World


@dataclass(frozen=True)
class CameraParams:
    """Resolution, field of view and noise of the depth camera over a container."""

    width: int = 320
    height: int = 240
    # Height of the optical centre above the container floor (m). Higher shrinks blind zones
    # (the paper's remedy); the fitted field of view keeps the pixels per cell the same.
    mount_height: float = 4.0
    # Vertical field of view (deg); None fits the container's walls with `fit_margin`.
    fov_deg: float | None = None
    fit_margin: float = 1.1
    near: float = 0.1
    # Far clipping plane (m); None: 1.5 x the mount height (the floor must stay in range).
    far: float | None = None
    # Gaussian depth noise: sigma = noise_sigma + noise_quadratic * depth^2 (m), as stereo.
    noise_sigma: float = 0.0
    noise_quadratic: float = 0.0
    # Share of pixels returned invalid (NaN), independently per pixel.
    dropout: float = 0.0

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f'camera resolution must be at least 8x8, got '
                             f'{self.width}x{self.height}')
        if self.fov_deg is not None and not 1.0 <= self.fov_deg < 170.0:
            raise ValueError(f'camera fov_deg must be in [1, 170), got {self.fov_deg}')
        if not 0.0 < self.near < self.far_plane:
            raise ValueError(f'camera needs 0 < near < far, got {self.near}, {self.far}')
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f'camera dropout must be in [0, 1), got {self.dropout}')
        if self.mount_height <= self.near:
            raise ValueError(f'camera mount_height {self.mount_height} m must exceed near')
        if self.far_plane <= self.mount_height:
            raise ValueError(f'camera far {self.far} m must exceed mount_height '
                             f'{self.mount_height} m (the floor would read as no return)')

    @property
    def far_plane(self) -> float:
        return 1.5 * self.mount_height if self.far is None else self.far


def fit_fov_deg(params: CameraParams, length: float, width: float, wall_height: float) -> float:
    """Vertical FOV (deg) that shows the whole rim of a length x width container (x along image
    columns) from the camera's height, with the margin."""
    dist = params.mount_height - wall_height
    if dist <= 0:
        raise ValueError(f'camera mount_height {params.mount_height} m is not above the '
                         f'container walls ({wall_height} m)')
    half_x = params.fit_margin * (length / 2) / dist
    half_y = params.fit_margin * (width / 2) / dist
    # Needed vertical half-angle tangent: the column direction scales by the aspect ratio.
    tan_v = max(half_y, half_x * params.height / params.width)
    return float(np.rad2deg(2 * np.arctan(tan_v)))


class DepthCamera:
    """A camera looking straight down at `target` (world), image columns along world +x
    turned by `yaw` about z (the container's x, mounted over a container of that yaw)."""

    def __init__(self, params: CameraParams, target: np.ndarray, fov_deg: float,
                 yaw: float = 0.0) -> None:
        self.params = params
        self.fov_deg = float(fov_deg)
        self.target = np.asarray(target, dtype=float)
        self.position = self.target + np.array([0.0, 0.0, params.mount_height])
        # Optical z down (-world z), optical x along +world x (turned by yaw), so optical y is
        # -world y (turned by yaw).
        c, s = np.cos(yaw), np.sin(yaw)
        self.rotation = look_at_rotation(forward=[0, 0, -1], down=[s, -c, 0])
        fy = (params.height / 2) / np.tan(np.deg2rad(self.fov_deg) / 2)
        self.fx = self.fy = float(fy)
        # TinyRenderer samples pixel u at NDC x = 2u / W - 1, and (its rows are flipped) row v at
        # NDC y = 1 - 2 (v + 1) / H: the principal point is (W/2, H/2 - 1), not the pixel-centre
        # convention's ((W-1)/2, (H-1)/2). Measured: box edges otherwise read 0.5 px (columns)
        # and 1 px (rows) off.
        self.cx = params.width / 2
        self.cy = params.height / 2 - 1
        up = -self.rotation[:, 1]
        self._view = pb.computeViewMatrix(list(self.position), list(self.target), list(up))
        self._proj = pb.computeProjectionMatrixFOV(self.fov_deg, params.width / params.height,
                                                   params.near, params.far_plane)

    def pose_world(self) -> np.ndarray:
        """4x4 transform of the optical frame in the world."""
        t = np.eye(4)
        t[:3, :3] = self.rotation
        t[:3, 3] = self.position
        return t

    def camera_info(self, frame_id: str = 'camera_optical_frame') -> dict:
        """CameraInfo fields as plain lists (row-major k 3x3, p 3x4, r identity, plumb_bob)."""
        k = [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
        p = [self.fx, 0.0, self.cx, 0.0, 0.0, self.fy, self.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        return {'width': self.params.width, 'height': self.params.height, 'k': k, 'p': p,
                'd': [0.0] * 5, 'r': [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                'distortion_model': 'plumb_bob', 'frame_id': frame_id}

    def render(self, world: World, rng: np.random.Generator | None = None,
               rgb: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Metric depth (H, W) float32 with NaN where invalid, and the RGB image if asked."""
        w, h = self.params.width, self.params.height
        flags = pb.ER_NO_SEGMENTATION_MASK
        _, _, rgba, zbuf, _ = pb.getCameraImage(w, h, self._view, self._proj,
                                                renderer=pb.ER_TINY_RENDERER, flags=flags,
                                                shadow=0, physicsClientId=world.client)
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(h, w)
        depth = depth_from_zbuffer(zbuf, self.params.near, self.params.far_plane)
        depth = self._corrupt(depth, rng)
        image = None
        if rgb:
            image = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        return depth, image

    def _corrupt(self, depth: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        p = self.params
        if p.noise_sigma <= 0 and p.noise_quadratic <= 0 and p.dropout <= 0:
            return depth
        if rng is None:
            raise ValueError('a noisy camera needs an rng (numpy Generator) to render')
        if p.noise_sigma > 0 or p.noise_quadratic > 0:
            sigma = p.noise_sigma + p.noise_quadratic * depth * depth
            depth = depth + (rng.standard_normal(depth.shape) * sigma).astype(np.float32)
        if p.dropout > 0:
            depth = np.where(rng.random(depth.shape) < p.dropout, np.float32(np.nan), depth)
        return depth.astype(np.float32)


def depth_from_zbuffer(zbuf: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth buffer in [0, 1] to metric depth along the optical axis (float32, NaN for
    pixels at the far plane: no return)."""
    depth = far * near / (far - (far - near) * zbuf)
    depth = np.where(zbuf >= 1.0 - 1e-7, np.nan, depth)
    return depth.astype(np.float32)
