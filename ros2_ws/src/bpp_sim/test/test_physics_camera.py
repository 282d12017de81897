"""Depth camera and heightmap from depth: metric depth, CameraInfo, known layouts, blind cells."""

import numpy as np
import pytest

from bpp_sim.physics.camera import CameraParams, depth_from_zbuffer
from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.heightmap import (ObservedHeightmap, heightmap_from_depth,
                                       remembered_blind)
from bpp_sim.physics.parcels import ParcelSpec
from bpp_sim.physics.placement import PlacementErrorModel

CELL = 0.01
GRID = (120, 80)
# (size, min corner) in metres, in the container frame; a layout with a stack.
LAYOUT = [((0.30, 0.20, 0.25), (0.00, 0.00, 0.00)),
          ((0.40, 0.30, 0.10), (0.50, 0.40, 0.00)),
          ((0.20, 0.20, 0.15), (0.55, 0.45, 0.10)),
          ((0.25, 0.35, 0.40), (0.90, 0.00, 0.00))]


def _cell_with_layout(camera: CameraParams | None = None) -> Cell:
    cell = Cell(CellConfig(camera=camera or CameraParams(),
                           placement_error=PlacementErrorModel.exact()))
    for n, (size, corner) in enumerate(LAYOUT):
        centre = np.add(corner, np.divide(size, 2))
        cell.place_direct(ParcelSpec.from_size(f'b{n}', size), 0, centre, 0.0,
                          np.random.default_rng(n))
        cell.settle()
    return cell


def _expected_heights() -> np.ndarray:
    h = np.zeros(GRID)
    for size, corner in LAYOUT:
        i0, j0 = round(corner[0] / CELL), round(corner[1] / CELL)
        i1, j1 = i0 + round(size[0] / CELL), j0 + round(size[1] / CELL)
        h[i0:i1, j0:j1] = np.maximum(h[i0:i1, j0:j1], corner[2] + size[2])
    return h


def test_depth_buffer_converts_to_metric_depth():
    near, far = 0.1, 6.0
    depth = np.array([0.5, 2.0, 5.0])
    zbuf = (far - far * near / depth) / (far - near)
    np.testing.assert_allclose(depth_from_zbuffer(zbuf, near, far), depth, rtol=1e-5)
    assert np.isnan(depth_from_zbuffer(np.array([1.0]), near, far)[0])


def test_camera_info_projects_a_box_top_to_its_pixel_and_depth():
    cell = _cell_with_layout()
    info = cell.camera_info(0)
    depth, _ = cell.render_depth(0)
    assert depth.dtype == np.float32 and depth.shape == (info['height'], info['width'])
    k = np.array(info['k']).reshape(3, 3)
    np.testing.assert_allclose(np.array(info['p']).reshape(3, 4)[:, :3], k)
    # Centre of the tallest box's top, into the optical frame, through k.
    top = np.array([0.9 + 0.125, 0.175, 0.40, 1.0])
    p_opt = np.linalg.inv(cell.container_from_optical(0)) @ top
    u, v, _ = k @ (p_opt[:3] / p_opt[2])
    assert depth[int(round(v)), int(round(u))] == pytest.approx(p_opt[2], abs=3e-3)
    cell.close()


def test_depth_to_heightmap_recovers_a_known_layout_within_one_cell():
    cell = _cell_with_layout(CameraParams(width=640, height=480, mount_height=4.0))
    obs = cell.observe(0, GRID, CELL)
    cell.close()
    expected = _expected_heights()
    # Every seen cell reads the true height of a cell at most one cell away; blind cells (the
    # shadow behind the tall box) read no lower than the truth.
    pad = np.pad(expected, 1, mode='edge')
    shifts = np.stack([pad[a:a + GRID[0], b:b + GRID[1]] for a in range(3) for b in range(3)])
    near = np.abs(shifts - obs.heights).min(axis=0) < 0.01
    assert near[obs.seen].all()
    assert (obs.heights[~obs.seen] >= expected[~obs.seen] - 0.005).all()
    assert obs.occluded_cells < 0.03 * expected.size
    assert np.abs(obs.heights - expected)[expected == 0.40].max() < 0.005
    assert np.mean(np.abs(obs.heights - expected) < 0.005) > 0.95


def test_blind_cells_are_counted_and_shrink_with_camera_height():
    occluded = []
    for mount in (1.6, 4.0):
        cell = _cell_with_layout(CameraParams(mount_height=mount))
        obs = cell.observe(0, GRID, CELL)
        occluded.append(obs.occluded_cells)
        # Filled conservatively: no blind cell reads lower than the true surface under it.
        assert (obs.heights[~obs.seen] >= _expected_heights()[~obs.seen] - 0.005).all()
        cell.close()
    assert occluded[0] > occluded[1]
    assert occluded[0] > 0


def test_heightmap_from_a_synthetic_plane_and_full_dropout():
    # Camera 1 m above the floor looking down; a flat floor at depth 1 m everywhere.
    k = [100.0, 0, 49.5, 0, 100.0, 39.5, 0, 0, 1]
    t = np.eye(4)
    t[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
    t[:3, 3] = [0.5, 0.4, 1.0]
    depth = np.full((80, 100), 1.0, dtype=np.float32)
    obs = heightmap_from_depth(depth, k, t, (10, 8), 0.1, 0.8)
    assert obs.occluded_cells == 0 and np.abs(obs.heights).max() < 1e-6
    blind = heightmap_from_depth(np.full_like(depth, np.nan), k, t, (10, 8), 0.1, 0.8)
    assert blind.occluded_cells == 80 and (blind.heights == 0.8).all()
    with pytest.raises(ValueError, match='occlusion'):
        heightmap_from_depth(depth, k, t, (10, 8), 0.1, 0.8, occlusion='guess')


def test_noise_and_dropout_need_an_rng_and_apply():
    params = CameraParams(width=64, height=48, noise_sigma=0.002, dropout=0.1)
    cell = Cell(CellConfig(camera=params))
    with pytest.raises(ValueError, match='rng'):
        cell.render_depth(0)
    depth, _ = cell.render_depth(0, rng=np.random.default_rng(0))
    cell.close()
    clean = Cell(CellConfig(camera=CameraParams(width=64, height=48)))
    truth, _ = clean.render_depth(0)
    clean.close()
    valid = np.isfinite(truth)  # the floor outside the container is not drawn: no return
    assert 0.05 < np.isnan(depth[valid]).mean() < 0.15
    kept = valid & np.isfinite(depth)
    assert 0.0005 < np.abs(depth[kept] - truth[kept]).mean() < 0.005


def _hidden_behind(heights: np.ndarray, blind: np.ndarray, bound: float) -> ObservedHeightmap:
    out = np.where(blind, bound, heights).astype(np.float32)
    return ObservedHeightmap(out, ~blind, int(blind.sum()), 0)


def test_blind_cells_keep_the_earlier_view_capped_by_the_ray_bound():
    memory = np.zeros((20, 20), dtype=np.float32)
    memory[0:5, 0:5] = 0.3          # a box seen before
    seen_before = np.ones((20, 20), dtype=bool)
    now = memory.copy()
    now[8:12, 8:12] = 0.4           # the new box, where it was expected
    blind = np.zeros((20, 20), dtype=bool)
    blind[12:14, 8:12] = True       # its shadow
    blind[0:2, 0:2] = True          # the old box top, now hidden, bound below what was seen
    obs = _hidden_behind(now, blind, 0.2)
    expected = np.zeros((20, 20), dtype=bool)
    expected[7:13, 7:13] = True
    out = remembered_blind(obs, memory, seen_before, expected, 0.4, 16, 0.01, 3)
    assert np.allclose(out[12:14, 8:12], 0.0)       # the floor seen before, not the ray bound
    assert np.allclose(out[0:2, 0:2], 0.2)          # the camera rules out the old 0.3 now
    assert np.array_equal(out[~blind], now[~blind])  # seen cells are the camera's


def test_blind_cells_near_an_unexpected_change_or_an_unseen_box_take_the_ray_bound():
    memory = np.zeros((30, 30), dtype=np.float32)
    seen_before = np.ones((30, 30), dtype=bool)
    blind = np.zeros((30, 30), dtype=bool)
    blind[20:22, 0:4] = True
    blind[0:2, 26:30] = True
    now = memory.copy()
    now[14:19, 0:5] = 0.2          # something moved that nobody placed there
    obs = _hidden_behind(now, blind, 0.5)
    out = remembered_blind(obs, memory, seen_before, None, 0.0, 0, 0.01, 3)
    assert np.allclose(out[20:22, 0:4], 0.5)        # within reach: the conservative bound
    assert np.allclose(out[0:2, 26:30], 0.0)        # far from it: remembered
    # A one-cell flicker is no box moving when the smallest side is 3 cells.
    now = memory.copy()
    now[19, 0] = 0.2
    out = remembered_blind(_hidden_behind(now, blind, 0.5), memory, seen_before, None, 0.0, 0,
                           0.01, 3, edge_cells=3)
    assert np.allclose(out[20:22, 0:4], 0.0)
    # The new box's top not seen where expected: it may lean into the hidden cells.
    expected = np.zeros((30, 30), dtype=bool)
    expected[15:20, 0:5] = True
    out = remembered_blind(_hidden_behind(memory, blind, 0.5), memory, seen_before, expected,
                           0.3, 25, 0.01, 3)
    assert np.allclose(out[20:22, 0:4], 0.5)
    assert np.allclose(out[0:2, 26:30], 0.0)


def test_partly_free_cells_are_the_edges_a_box_covers_in_part():
    cell = Cell(CellConfig(placement_error=PlacementErrorModel.exact()))
    rng = np.random.default_rng(0)
    # One box flush with the grid (x 0.10..0.40, y 0.10..0.30), one 6 mm past its grid lines
    # in +x (x 0.60..0.906) and +y (y 0.10..0.306), both 0.3 m tall.
    for n, (size, lo) in enumerate((((0.30, 0.20, 0.30), (0.10, 0.10)),
                                    ((0.306, 0.206, 0.30), (0.60, 0.10)))):
        centre = np.array([lo[0] + size[0] / 2, lo[1] + size[1] / 2, size[2] / 2])
        cell.place_direct(ParcelSpec.from_size(f'p{n}', size), 0, centre, 0.0, rng)
        cell.settle()
    obs = cell.observe(0, GRID, CELL, min_coverage=0.3)
    cell.close()
    assert obs.partial is not None
    # Flush: no cell around the first box is partly free (its side faces lie on grid lines).
    assert not obs.partial[8:42, 8:32].any()
    # 6 mm over: the row it reaches into reads its height and is partly free. The camera looks
    # down from over the middle (x 0.6, y 0.4), so the free part of that row is in view; the
    # free part of the column x = 90 lies behind the box's +x side and is not.
    assert np.rint(obs.heights[62:90, 30] / CELL).min() == 30
    assert obs.partial[62:90, 30].mean() > 0.8
    assert not obs.partial[62:90, 29].any()
    assert not obs.partial[90, 10:29].any()


def test_the_points_place_a_box_face_finer_than_the_cells():
    """ObservedHeightmap.points: where a box's top ends, to about a pixel (4 mm at 320 px over
    the container), never past its face; nothing of the walls' rim."""
    cell = Cell(CellConfig(placement_error=PlacementErrorModel.exact()))
    size, lo = (0.306, 0.206, 0.30), (0.60, 0.10)
    centre = np.array([lo[0] + size[0] / 2, lo[1] + size[1] / 2, size[2] / 2])
    cell.place_direct(ParcelSpec.from_size('p0', size), 0, centre, 0.0, np.random.default_rng(0))
    cell.settle()
    obs = cell.observe(0, GRID, CELL)
    cell.close()
    pts = obs.points
    assert pts is not None and pts.shape[1] == 3
    top = pts[(pts[:, 2] > 0.29) & (np.abs(pts[:, 1] - centre[1]) < 0.05)]
    assert 0.906 - 0.005 < top[:, 0].max() <= 0.906 + 1e-3
    assert 0.60 - 1e-3 <= top[:, 0].min() < 0.60 + 0.005
    assert (pts[:, 2] < 0.75).all()   # the rim (0.8 m) is not a point over the floor


def test_hidden_planned_cells_of_a_box_seen_as_planned_take_its_top():
    memory = np.zeros((20, 20), dtype=np.float32)
    seen_before = np.ones((20, 20), dtype=bool)
    now = memory.copy()
    now[8:13, 8:12] = 0.1           # the new box's top, as expected ...
    blind = np.zeros((20, 20), dtype=bool)
    blind[8, 8:12] = True           # ... but one of its columns hidden behind a tall box
    obs = _hidden_behind(now, blind, 0.3)
    expected = np.zeros((20, 20), dtype=bool)
    expected[7:14, 7:13] = True
    footprint = np.zeros((20, 20), dtype=bool)
    footprint[8:13, 8:12] = True
    out = remembered_blind(obs, memory, seen_before, expected, 0.1, 20, 0.01, 1,
                           footprint=footprint)
    assert np.allclose(out[8, 8:12], 0.1)   # the box's top, not the floor seen before it came
    out = remembered_blind(obs, memory, seen_before, expected, 0.1, 20, 0.01, 1)
    assert np.allclose(out[8, 8:12], 0.0)   # without the footprint: the remembered floor
    # Seen a cell lower on part of it (it tilted onto a step within the level tolerance):
    # where it was planned, given that slack; moved, without it.
    tilted = now.copy()
    tilted[10:13, 8:12] = 0.09
    obs = _hidden_behind(tilted, blind, 0.3)
    out = remembered_blind(obs, memory, seen_before, expected, 0.1, 20, 0.01, 1,
                           footprint=footprint, top_slack=0.01)
    assert np.allclose(out[8, 8:12], 0.1)
    out = remembered_blind(obs, memory, seen_before, expected, 0.1, 20, 0.01, 1,
                           footprint=footprint)
    assert np.allclose(out[8, 8:12], 0.3)
    # Its top not seen on enough cells: the ray bound, footprint or not.
    out = remembered_blind(_hidden_behind(memory, footprint, 0.3), memory, seen_before,
                           expected, 0.1, 20, 0.01, 1, footprint=footprint)
    assert np.allclose(out[8:13, 8:12], 0.3)


def test_placement_bias_leans_the_release_and_is_validated():
    model = PlacementErrorModel(position_sigma=0.0, yaw_sigma=0.0, bias=(-0.01, 0.0))
    offset, dyaw = model.sample(np.random.default_rng(0))
    assert np.allclose(offset[:2], (-0.01, 0.0)) and dyaw == 0.0
    with pytest.raises(ValueError, match='bias'):
        PlacementErrorModel(bias=(np.nan, 0.0))
