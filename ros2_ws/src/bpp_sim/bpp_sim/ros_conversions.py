"""numpy <-> ROS message conversions for depth images, heightmaps, camera info and poses.

Messages only, no rclpy: the nodes call these, and tests use them without a ROS graph.
cv_bridge is not in the ROS 2 wheels, and the Image layout is simple (height, width, encoding,
step, data), so depth images are converted here directly.

Depth follows REP 118: `32FC1` in metres along the optical axis (NaN invalid, -Inf too close,
+Inf no return) or `16UC1` in millimetres with 0 invalid. Consumers accept both; this module
returns float32 metres with NaN wherever the value is not a valid range.
"""

from __future__ import annotations

import math
import sys

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion
import numpy as np
from sensor_msgs.msg import CameraInfo, Image

_BIG_ENDIAN = sys.byteorder == 'big'


def depth_to_image_msg(depth_m: np.ndarray, stamp: Time | None = None, frame_id: str = '',
                       encoding: str = '32FC1') -> Image:
    """A metric depth array (H, W) as an Image, in `32FC1` metres or `16UC1` millimetres."""
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise ValueError(f'depth must be 2-D (H, W), got shape {depth.shape}')
    msg = Image()
    msg.header.stamp = stamp if stamp is not None else Time()
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(depth.shape[0]), int(depth.shape[1])
    msg.is_bigendian = int(_BIG_ENDIAN)
    if encoding == '32FC1':
        data = np.ascontiguousarray(depth, dtype=np.float32)
        msg.step = msg.width * 4
    elif encoding == '16UC1':
        mm = np.where(np.isfinite(depth) & (depth > 0), np.round(depth * 1000.0), 0)
        data = np.ascontiguousarray(np.clip(mm, 0, 65535), dtype=np.uint16)
        msg.step = msg.width * 2
    else:
        raise ValueError(f'unsupported depth encoding {encoding!r} (use 32FC1 or 16UC1)')
    msg.encoding = encoding
    msg.data = data.tobytes()
    return msg


def image_msg_to_depth(msg: Image) -> np.ndarray:
    """Metric depth (H, W) float32 from a `32FC1` or `16UC1` Image; NaN where invalid."""
    dtypes = {'32FC1': np.float32, '16UC1': np.uint16}
    if msg.encoding not in dtypes:
        raise ValueError(f'depth image encoding {msg.encoding!r} is not 32FC1 or 16UC1')
    dtype = np.dtype(dtypes[msg.encoding]).newbyteorder('>' if msg.is_bigendian else '<')
    itemsize = dtype.itemsize
    if msg.step < msg.width * itemsize or len(msg.data) < msg.step * msg.height:
        raise ValueError(f'depth image {msg.width}x{msg.height} step {msg.step} does not fit '
                         f'its {len(msg.data)} bytes')
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8, count=msg.step * msg.height)
    rows = raw.reshape(msg.height, msg.step)[:, :msg.width * itemsize]
    values = np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width)
    if msg.encoding == '16UC1':
        depth = values.astype(np.float32) / 1000.0
        depth[values == 0] = np.nan
        return depth
    depth = values.astype(np.float32)
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return depth


def heightmap_to_image_msg(heights_m: np.ndarray, stamp: Time | None = None,
                           frame_id: str = '') -> Image:
    """A heightmap (L, W) in metres as a `32FC1` Image: row i = x cell i, column j = y cell j."""
    return depth_to_image_msg(heights_m, stamp, frame_id, encoding='32FC1')


def image_msg_to_heightmap(msg: Image) -> np.ndarray:
    """The inverse of heightmap_to_image_msg (heights may be 0, so no depth validity rule)."""
    if msg.encoding != '32FC1':
        raise ValueError(f'heightmap image encoding {msg.encoding!r} is not 32FC1')
    dtype = np.dtype(np.float32).newbyteorder('>' if msg.is_bigendian else '<')
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8, count=msg.step * msg.height)
    rows = raw.reshape(msg.height, msg.step)[:, :msg.width * 4]
    return np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width).astype(
        np.float32)


def camera_info_msg(k: np.ndarray, width: int, height: int, stamp: Time | None = None,
                    frame_id: str = '', p: np.ndarray | None = None) -> CameraInfo:
    """CameraInfo of an ideal pinhole camera: k 3x3, p 3x4 (from k if not given), no distortion."""
    k = np.asarray(k, dtype=float).reshape(3, 3)
    p = np.hstack([k, np.zeros((3, 1))]) if p is None else np.asarray(p, dtype=float)
    msg = CameraInfo()
    msg.header.stamp = stamp if stamp is not None else Time()
    msg.header.frame_id = frame_id
    msg.width, msg.height = int(width), int(height)
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [float(v) for v in k.ravel()]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [float(v) for v in p.reshape(3, 4).ravel()]
    return msg


def intrinsics_from_camera_info(msg: CameraInfo) -> np.ndarray:
    """The 3x3 intrinsic matrix k of a CameraInfo."""
    k = np.asarray(msg.k, dtype=float).reshape(3, 3)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(f'camera_info k has no focal length: {list(msg.k)}')
    return k


def yaw_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def pose_msg(position, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0)) -> Pose:
    """A Pose from a position (3,) and a quaternion (x, y, z, w)."""
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
    return Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def pose_to_arrays(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion xyzw (4,)) of a Pose."""
    p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])


def yaw_of(quaternion: Quaternion) -> float:
    q = quaternion
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def joint_path(msg):
    """A trajectory_msgs/JointTrajectory as bpp_sim.cell_runtime.JointPath (plain data)."""
    from bpp_sim.cell_runtime import JointPath

    return JointPath(names=list(msg.joint_names),
                     times=[p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                            for p in msg.points],
                     positions=[list(p.positions) for p in msg.points],
                     velocities=[list(p.velocities) for p in msg.points],
                     stamp=msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
