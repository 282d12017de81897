"""ur10_urdf_path: a cached, PyBullet-loadable file with resolved mesh paths."""

import importlib.metadata
from pathlib import Path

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
