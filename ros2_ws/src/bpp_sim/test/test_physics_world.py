"""The PyBullet cell: settling heights, toppling reports, determinism, bad input."""

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.containers import ContainerGeometry
from bpp_sim.physics.parcels import ParcelSpec, spawn_parcel
from bpp_sim.physics.placement import PlacementErrorModel
from bpp_sim.physics.settling import settle
from bpp_sim.physics.world import PhysicsParams, World

EXACT = PlacementErrorModel.exact()


@pytest.fixture
def cell():
    c = Cell(CellConfig(placement_error=EXACT))
    yield c
    c.close()


def test_box_released_on_the_floor_settles_at_its_half_height():
    with World() as world:
        spec = ParcelSpec.from_size('a', (0.3, 0.2, 0.25))
        body = spawn_parcel(world, spec, np.array([0.0, 0.0, 0.3]))
        report = settle(world, [body])
        pos, _ = world.poses([body])
        assert report.settled
        assert pos[0, 2] == pytest.approx(0.125, abs=2e-3)


def test_box_on_the_container_floor_is_placed_where_planned(cell):
    spec = ParcelSpec.from_size('a', (0.4, 0.3, 0.2))
    planned = np.array([0.3, 0.2, 0.1])
    cell.place_direct(spec, 0, planned, 0.0, np.random.default_rng(0))
    assert cell.settle().settled
    out = cell.outcomes()['a']
    assert out['status'] == 'placed' and not out['displaced']
    np.testing.assert_allclose(out['centre'], planned, atol=3e-3)


def test_a_box_leaned_into_its_slide_is_not_displaced_and_one_moved_the_other_way_is(cell):
    # Released 3 cm along -x of its planned centre on open floor (a planned lean, the error
    # model's bias): it rests there, 3 cm from the centre, and that is as planned; the same
    # box released 3 cm the other way, with no lean planned, has moved 3 cm.
    spec = ParcelSpec.from_size('a', (0.3, 0.2, 0.2))
    planned = np.array([0.5, 0.4, 0.1])
    cell.place_direct(spec, 0, planned, 0.0, np.random.default_rng(0),
                      error=PlacementErrorModel(0.0, 0.0, bias=(-0.03, 0.0)))
    other = ParcelSpec.from_size('b', (0.3, 0.2, 0.2))
    planned_b = np.array([0.5, 0.1, 0.1])
    cell.place_direct(other, 0, planned_b, 0.0, np.random.default_rng(0),
                      error=PlacementErrorModel(0.0, 0.0, bias=(-0.03, 0.0)))
    cell.parcels['b'].lean = np.zeros(2)   # as if the 3 cm were not planned
    assert cell.settle().settled
    out = cell.outcomes()
    assert out['a']['status'] == 'placed' and not out['a']['displaced']
    assert out['a']['displacement'] < 3e-3
    np.testing.assert_allclose(out['a']['centre'][:2], [0.47, 0.4], atol=3e-3)
    assert out['b']['displaced'] and out['b']['displacement'] == pytest.approx(0.03, abs=3e-3)


def test_overhanging_stack_topples_and_is_reported(cell):
    rng = np.random.default_rng(0)
    base = ParcelSpec.from_size('base', (0.2, 0.2, 0.2))
    cell.place_direct(base, 0, np.array([0.5, 0.4, 0.1]), 0.0, rng)
    cell.settle()
    # A heavy long box resting on 1/5 of its length: its centre is far off the support.
    top = ParcelSpec.from_size('top', (0.5, 0.2, 0.1), mass=10.0)
    cell.place_direct(top, 0, np.array([0.5 + 0.1 + 0.25 - 0.1, 0.4, 0.25]), 0.0, rng)
    cell.settle()
    out = cell.outcomes()
    assert out['base']['status'] == 'placed'
    assert out['top']['status'] == 'toppled'
    assert out['top']['tilt'] > np.deg2rad(15)


def test_box_that_leaves_the_container_has_fallen(cell):
    spec = ParcelSpec.from_size('out', (0.2, 0.2, 0.2))
    rec = cell.place_direct(spec, 0, np.array([0.3, 0.4, 0.1]), 0.0, np.random.default_rng(0))
    # Knocked over the far wall onto the floor outside.
    geom = cell.containers[0]
    cell.world.set_pose(rec.body, geom.to_world([1.5, 0.4, 0.1]), [0, 0, 0, 1])
    cell.settle()
    assert cell.outcomes()['out']['status'] == 'fallen'


def test_release_is_kept_inside_the_walls(cell):
    spec = ParcelSpec.from_size('edge', (0.2, 0.2, 0.2))
    rec = cell.place_direct(spec, 0, np.array([0.05, 0.4, 0.1]), 0.0, np.random.default_rng(0))
    assert rec.released_centre[0] == pytest.approx(0.1)


def test_spawn_inside_a_neighbour_is_lifted_clear(cell):
    rng = np.random.default_rng(0)
    cell.place_direct(ParcelSpec.from_size('a', (0.3, 0.3, 0.3)), 0,
                      np.array([0.3, 0.3, 0.15]), 0.0, rng)
    cell.settle()
    rec = cell.place_direct(ParcelSpec.from_size('b', (0.3, 0.3, 0.3)), 0,
                            np.array([0.3, 0.3, 0.2]), 0.0, rng)
    assert rec.released_centre[2] >= 0.45 - 1e-3
    cell.settle()
    assert cell.outcomes()['a']['status'] == 'placed'


def _episode(seed: int) -> np.ndarray:
    cell = Cell(CellConfig())
    rng = np.random.default_rng(seed)
    for n in range(6):
        spec = ParcelSpec.from_size(f'b{n}', (0.2, 0.3, 0.15))
        cell.place_direct(spec, 0, np.array([0.15 + 0.25 * (n % 3), 0.2 + 0.35 * (n // 3),
                                             0.075]), 0.0, rng)
        cell.settle()
    _, pos, quat = cell.box_poses()
    cell.close()
    return np.hstack([pos, quat])


def test_a_fixed_seed_gives_the_same_episode_twice():
    a, b = _episode(3), _episode(3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, _episode(4))


def test_bad_input_is_named():
    with pytest.raises(ValueError, match='size'):
        ParcelSpec.from_size('x', (0.1, -0.2, 0.3))
    with pytest.raises(ValueError, match='mass'):
        ParcelSpec('x', (0.1, 0.2, 0.3), mass=0.0)
    with pytest.raises(ValueError, match='length'):
        ContainerGeometry(length=0.0)
    with pytest.raises(ValueError, match='solver_iterations'):
        PhysicsParams(solver_iterations=0)
    with pytest.raises(ValueError, match='release_height'):
        PlacementErrorModel(release_height=-1.0)


def test_duplicate_id_and_unknown_container_are_refused(cell):
    spec = ParcelSpec.from_size('a', (0.2, 0.2, 0.2))
    cell.place_direct(spec, 0, np.array([0.2, 0.2, 0.1]), 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match='already'):
        cell.place_direct(spec, 0, np.array([0.6, 0.2, 0.1]), 0.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match='container 3'):
        cell.place_direct(ParcelSpec.from_size('b', (0.2, 0.2, 0.2)), 3,
                          np.array([0.6, 0.2, 0.1]), 0.0, np.random.default_rng(0))


@given(st.permutations([0, 1, 2]), st.floats(-np.pi, np.pi))
@settings(max_examples=40, deadline=None)
def test_orientation_rotations_round_trip(perm, yaw):
    from bpp_sim.physics.transforms import (permutation_rotation, quat_from_matrix,
                                            quat_from_yaw, rotation_matrices, world_extents)
    r = permutation_rotation(tuple(perm))
    assert np.linalg.det(r) == pytest.approx(1.0)
    size = np.array([0.5, 0.3, 0.2])
    np.testing.assert_allclose(world_extents(size, quat_from_matrix(r))[0], size[list(perm)],
                               atol=1e-9)
    m = rotation_matrices(quat_from_yaw(yaw))[0] @ r
    np.testing.assert_allclose(rotation_matrices(quat_from_matrix(m))[0], m, atol=1e-9)
