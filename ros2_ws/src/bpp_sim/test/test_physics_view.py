"""What the container cameras see of the arm: Cell.arm_in_view against a real render from the
cell's render process (the arm drawn from its collision meshes, as the cell node renders)."""

import time

import numpy as np
import pytest

from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.heightmap import heightmap_from_depth
from bpp_sim.physics.render_process import DepthRenderer

pytest.importorskip('bpp_arm.layout')


@pytest.fixture(scope='module')
def cell_and_renderer():
    cell = Cell(CellConfig(with_arm=True))
    renderer = DepthRenderer(cell, seed=1)
    yield cell, renderer
    renderer.close()
    cell.close()


def _rendered_heights(cell, renderer) -> np.ndarray:
    renderer.request('stamp', 0)
    deadline = time.monotonic() + 60.0
    while (done := renderer.poll()) is None:
        assert time.monotonic() < deadline, 'the render process did not answer'
        time.sleep(0.01)
    stamp, images, decision = done
    assert stamp == 'stamp' and not decision
    geom = cell.containers[0]
    obs = heightmap_from_depth(images[0], cell.camera_info(0)['k'],
                               cell.container_from_optical(0), (60, 40), 0.02, geom.height,
                               occlusion='full')
    return obs.heights


@pytest.mark.parametrize('pan, in_view', [(0.0, False), (1.5, True), (2.0, True),
                                          (-1.5, False)])
def test_the_arm_is_in_view_exactly_when_the_camera_sees_it(cell_and_renderer, pan, in_view):
    from bpp_arm.layout import CellLayout

    cell, renderer = cell_and_renderer
    q = CellLayout().ready_q()
    q[0] += pan   # the ready pose turned about the shoulder: over the container or away
    cell.arm.reset_joints(q)
    assert cell.arm_in_view(0) is in_view
    heights = _rendered_heights(cell, renderer)
    # The container is empty: whatever stands above its floor in the image is the arm.
    if in_view:
        assert np.nanmax(heights) > 0.2
    else:
        assert np.nanmax(heights) < 0.01
