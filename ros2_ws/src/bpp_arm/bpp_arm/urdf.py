"""The UR10 / UR10e URDF for PyBullet, from the `example-robot-data` package.

`example-robot-data` ships `ur10_robot.urdf` whose mesh paths read `package://example-robot-data/`.
PyBullet does not resolve ROS package URLs, so the prefix is replaced by the installed share
directory and the result is written once to a cache file whose path is returned.

The package has no UR10e model. The `ur10e` variant is the UR10 file with its joint origins set
from the UR10e DH parameters (bpp_arm.kinematics.UR10E): kinematically a UR10e, drawn with the
UR10 meshes (visual and collision shapes are a few centimetres off; masses are the UR10's).

Frames of the file: the root link is `world` (fixed to `base_link`); the UR DH base frame `base`
is `base_link` turned by pi about z; `tool0` is the flange frame of the real driver.

`tool=(length, radius)` adds the suction tool as a link of the arm (`suction_tool`, fixed to
tool0): a cylinder from the flange to the cup face along tool0's z, so a simulation's tool
collides like the arm's links (the planner's scene models the same cylinder).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
from pathlib import Path
import tempfile
import xml.etree.ElementTree as ET

from bpp_arm.kinematics import robot_params

PACKAGE = 'example-robot-data'
_URDF_IN_SHARE = 'robots/ur_description/urdf/ur10_robot.urdf'
_URDF_IN_PACKAGE = 'share/example-robot-data/' + _URDF_IN_SHARE
_PACKAGE_URL = 'package://example-robot-data/'

# The UR10 file splits the DH offset d4 over three joints (shoulder, elbow, wrist 2 along y);
# the UR10e variant keeps that split with the UR10e shoulder and elbow offsets (ur_description).
_UR10E_SHOULDER_OFFSET = 0.176
_UR10E_ELBOW_OFFSET = 0.137


TOOL_LINK = 'suction_tool'


class URDFError(RuntimeError):
    """The URDF cannot be produced (package missing, unknown variant)."""


def _share_dir() -> Path:
    """The installed `.../share/example-robot-data` directory."""
    try:
        dist = importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        raise URDFError(f'the Python package {PACKAGE!r} is not installed; '
                        f'`pip install {PACKAGE}` (see requirements.txt)') from None
    for file in dist.files or ():
        if str(file).endswith(_URDF_IN_PACKAGE):
            urdf = Path(dist.locate_file(file))
            if urdf.is_file():
                # .../share/example-robot-data/robots/ur_description/urdf/ur10_robot.urdf
                return urdf.parents[3]
    raise URDFError(f'{PACKAGE} {dist.version} is installed but has no {_URDF_IN_PACKAGE}')


def _cache_dir() -> Path:
    base = os.environ.get('BPP_CACHE_DIR') or os.path.join(
        os.environ.get('XDG_CACHE_HOME') or os.path.expanduser('~/.cache'), 'bpp_cell')
    return Path(base) / 'urdf'


def _set_origin_xyz(root: ET.Element, joint: str, xyz: tuple[float, float, float]) -> None:
    node = root.find(f"./joint[@name='{joint}']/origin")
    if node is None:
        raise URDFError(f'the UR10 URDF has no origin for joint {joint!r}')
    node.set('xyz', ' '.join(repr(float(v)) for v in xyz))


def _ur10e_text(ur10_text: str) -> str:
    """The UR10 URDF with its joint origins moved to the UR10e's DH geometry."""
    p = robot_params('ur10e')
    root = ET.fromstring(ur10_text)
    wrist_2_y = p.d4 - _UR10E_SHOULDER_OFFSET + _UR10E_ELBOW_OFFSET
    _set_origin_xyz(root, 'shoulder_pan_joint', (0.0, 0.0, p.d1))
    _set_origin_xyz(root, 'shoulder_lift_joint', (0.0, _UR10E_SHOULDER_OFFSET, 0.0))
    _set_origin_xyz(root, 'elbow_joint', (0.0, -_UR10E_ELBOW_OFFSET, -p.a2))
    _set_origin_xyz(root, 'wrist_1_joint', (0.0, 0.0, -p.a3))
    _set_origin_xyz(root, 'wrist_2_joint', (0.0, wrist_2_y, 0.0))
    _set_origin_xyz(root, 'wrist_3_joint', (0.0, 0.0, p.d5))
    _set_origin_xyz(root, 'ee_fixed_joint', (0.0, p.d6, 0.0))
    _set_origin_xyz(root, 'wrist_3_link-tool0_fixed_joint', (0.0, p.d6, 0.0))
    root.set('name', 'ur10e')
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding='unicode')


def _with_tool(text: str, length: float, radius: float) -> str:
    """The URDF with the suction tool as a link fixed to tool0: a cylinder of `radius` from
    the flange to the cup face `length` along tool0's z."""
    if not (length > 0 and radius > 0):
        raise URDFError(f'the tool needs a length and a radius > 0 m, got {length}, {radius}')
    root = ET.fromstring(text)
    mass = 0.5   # kg: a suction gripper's
    inertia = mass * (3 * radius ** 2 + length ** 2) / 12
    cylinder = f'<cylinder radius="{radius!r}" length="{length!r}"/>'
    link = ET.fromstring(
        f'<link name="{TOOL_LINK}"><inertial><mass value="{mass}"/>'
        f'<origin xyz="0 0 {length / 2!r}"/><inertia ixx="{inertia!r}" ixy="0" ixz="0" '
        f'iyy="{inertia!r}" iyz="0" izz="{mass * radius ** 2 / 2!r}"/></inertial>'
        f'<visual><origin xyz="0 0 {length / 2!r}"/><geometry>{cylinder}</geometry></visual>'
        f'<collision><origin xyz="0 0 {length / 2!r}"/><geometry>{cylinder}</geometry>'
        f'</collision></link>')
    joint = ET.fromstring(
        f'<joint name="tool0-{TOOL_LINK}_fixed_joint" type="fixed"><parent link="tool0"/>'
        f'<child link="{TOOL_LINK}"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>')
    root.append(link)
    root.append(joint)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding='unicode')


def ur10_urdf_path(variant: str = 'ur10', tool: tuple[float, float] | None = None) -> str:
    """Path of a PyBullet-loadable URDF of the arm (`ur10` or `ur10e`), cached on first call;
    tool: (length, radius) m of the suction tool added as a link (`TOOL_LINK`).

    Raises URDFError when example-robot-data is missing or the variant is unknown.
    """
    robot_params(variant)  # validates the name with a clear error
    share = _share_dir()
    source = share / _URDF_IN_SHARE
    text = source.read_text(encoding='utf-8').replace(_PACKAGE_URL, str(share) + '/')
    if variant == 'ur10e':
        text = _ur10e_text(text)
    if tool is not None:
        text = _with_tool(text, float(tool[0]), float(tool[1]))
    # The name carries a digest of the content, so a moved venv or a new package version gets
    # its own file and an existing one never needs rewriting.
    digest = hashlib.sha256(text.encode('utf-8')).hexdigest()[:12]
    cache = _cache_dir()
    path = cache / f'{variant}_{digest}.urdf'
    if not path.is_file():
        cache.mkdir(parents=True, exist_ok=True)
        # Write then rename: concurrent processes never see a half-written file.
        fd, tmp = tempfile.mkstemp(dir=cache, suffix='.urdf.tmp')
        with os.fdopen(fd, 'w', encoding='utf-8') as f:
            f.write(text)
        os.replace(tmp, path)
    return str(path)
