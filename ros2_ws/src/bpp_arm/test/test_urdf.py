"""ur10_urdf_path: a cached, PyBullet-loadable file with resolved mesh paths."""

import importlib.metadata
from pathlib import Path

import numpy as np
import pytest

from bpp_arm import urdf


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv('BPP_CACHE_DIR', str(tmp_path))


@pytest.mark.parametrize('variant', ['ur10', 'ur10e'])
def test_urdf_is_written_once_with_resolved_meshes(variant):
    path = urdf.ur10_urdf_path(variant)
    text = Path(path).read_text(encoding='utf-8')
    assert 'package://' not in text
    assert 'shoulder_pan_joint' in text and 'tool0' in text
    mtime = Path(path).stat().st_mtime_ns
    assert urdf.ur10_urdf_path(variant) == path
    assert Path(path).stat().st_mtime_ns == mtime
    meshes = [part.split('"', 1)[0] for part in text.split('<mesh filename="')[1:]]
    assert len(meshes) >= 12
    assert all(Path(m).is_file() for m in meshes)


def test_variants_differ():
    assert urdf.ur10_urdf_path('ur10') != urdf.ur10_urdf_path('ur10e')


def test_unknown_variant_is_named():
    with pytest.raises(ValueError, match='ur5'):
        urdf.ur10_urdf_path('ur5')


def test_missing_package_is_a_clear_error(monkeypatch):
    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)
    monkeypatch.setattr(urdf.importlib.metadata, 'distribution', missing)
    with pytest.raises(urdf.URDFError, match='example-robot-data'):
        urdf.ur10_urdf_path()


def test_the_suction_tool_is_a_link_fixed_to_tool0():
    pb = pytest.importorskip('pybullet')
    path = urdf.ur10_urdf_path('ur10', tool=(0.1, 0.03))
    assert path != urdf.ur10_urdf_path('ur10')
    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(path, useFixedBase=True, physicsClientId=client)
        links = {pb.getJointInfo(body, j, physicsClientId=client)[12].decode(): j
                 for j in range(pb.getNumJoints(body, physicsClientId=client))}
        tool = links[urdf.TOOL_LINK]
        assert pb.getJointInfo(body, tool, physicsClientId=client)[16] == links['tool0']
        assert pb.getCollisionShapeData(body, tool, physicsClientId=client)
        # A cylinder 6 cm across from the flange to the cup face 0.1 m along tool0's z (at
        # the zero pose tool0's axes are the base's).
        t0 = pb.getLinkState(body, links['tool0'], physicsClientId=client)
        z = pb.getMatrixFromQuaternion(t0[5])[2::3]
        lo, hi = (np.array(v) for v in pb.getAABB(body, tool, physicsClientId=client))
        assert sorted(hi - lo) == pytest.approx([0.06, 0.06, 0.1], abs=0.01)
        np.testing.assert_allclose((lo + hi) / 2, np.array(t0[4]) + 0.05 * np.array(z),
                                   atol=0.005)
    finally:
        pb.disconnect(client)
    with pytest.raises(urdf.URDFError, match='length and a radius'):
        urdf.ur10_urdf_path('ur10', tool=(0.0, 0.03))
