"""The cell's containers where bpp_arm.layout puts them (each frame's origin in the corner far
from the arm), two mirrored across the arm, each with its camera, clear of the conveyor and
the pedestal, reached by plans the arm follows in PyBullet; more than the UR10 reaches is
refused."""

from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest

from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.containers import ContainerGeometry
from bpp_sim.physics.parcels import ParcelSpec
from bpp_sim.physics.placement import PlacementErrorModel

layout_mod = pytest.importorskip('bpp_arm.layout')
planning = pytest.importorskip('bpp_arm.planning')
bench = pytest.importorskip('bpp_arm.bench')


@pytest.fixture(scope='module')
def cell():
    c = Cell(CellConfig(with_arm=True, n_containers=2))
    yield c
    c.close()


def test_one_container_stands_beside_the_arm_its_frame_from_the_far_corner():
    geom = CellConfig().container_geometry(0)
    assert geom.origin == (0.6, 1.25, 0.02) and geom.yaw == pytest.approx(np.pi)
    assert geom == replace(ContainerGeometry(), origin=(0.6, 1.25, 0.02), yaw=np.pi)
    # Its walls stand where a yaw-0 container with its origin by the arm had them.
    np.testing.assert_allclose(geom.to_world([[0.0, 0.0, 0.0], [1.2, 0.8, 0.0]]),
                               [[0.6, 1.25, 0.02], [-0.6, 0.45, 0.02]], atol=1e-12)
    for inner, t in [((0.8, 0.8, 0.8), 0.02), ((1.0, 0.6, 0.5), 0.03)]:
        cfg = CellConfig(container=ContainerGeometry(*inner, wall_thickness=t))
        assert cfg.container_geometry(0).origin == pytest.approx((inner[0] / 2, 0.45 + inner[1],
                                                                  t))


def test_a_parcel_in_the_turned_frame_is_where_the_frame_and_the_camera_say():
    # Container 0 (yaw pi): a parcel planned at its frame's (0.2, 0.15) stands by the far
    # wall at the conveyor's end in the world, and its camera's heightmap shows it there.
    c = Cell(CellConfig())
    try:
        spec = ParcelSpec('a', (0.3, 0.2, 0.25), 2.0)
        rec = c.place_direct(spec, 0, np.array([0.2, 0.15, 0.125]), 0.0,
                             np.random.default_rng(0),
                             PlacementErrorModel.exact())
        c.settle()
        _, pos, _ = c.box_poses(['a'])
        np.testing.assert_allclose(pos[0][:2], [0.6 - 0.2, 1.25 - 0.15], atol=0.01)
        out = c.outcomes()['a']
        assert out['status'] == 'placed' and out['tilt'] < 0.02
        np.testing.assert_allclose(out['centre'][:2], [0.2, 0.15], atol=0.01)
        assert rec.container == 0
        hm = c.observe(0, (120, 80), 0.01).heights
        assert hm[6:34, 6:24].min() > 0.22          # the box: x 0.05-0.35, y 0.05-0.25 m
        assert hm[40:110, 5:75].max() < 0.02 and hm[5:110, 30:75].max() < 0.02
    finally:
        c.close()


def test_the_cell_and_the_planner_share_the_container_poses(cell):
    layout = layout_mod.CellLayout.for_cell(2)
    base = np.asarray(cell.arm.base_position)
    for k, geom in enumerate(cell.containers):
        np.testing.assert_allclose(base + layout.container_poses[k][:3], geom.origin_array,
                                   atol=1e-12)
    np.testing.assert_allclose(cell.containers[1].origin_array, [-0.6, -0.85, 0.02])


def test_the_planning_scene_has_the_conveyor_and_the_pedestal_where_the_cell_has_them(cell):
    # bpp_arm.collision builds them from CellLayout.conveyor_box / pedestal / floor_z (base).
    layout = layout_mod.CellLayout.for_cell(2)
    base = np.asarray(cell.arm.base_position)
    c = cell.world.client
    cx, cy, cz, hx, hy, hz = layout.conveyor_box
    lo, hi = pb.getAABB(cell.conveyor.belt, physicsClientId=c)
    np.testing.assert_allclose(np.asarray(lo) - base, [cx - hx, cy - hy, cz - hz], atol=2e-3)
    np.testing.assert_allclose(np.asarray(hi) - base, [cx + hx, cy + hy, cz + hz], atol=2e-3)
    px, py, radius, top = layout.pedestal
    lo, hi = pb.getAABB(cell.arm.pedestal, physicsClientId=c)
    bottom = layout.floor_z - layout_mod.PEDESTAL_GAP   # 5 mm into the floor
    np.testing.assert_allclose(np.asarray(lo) - base, [px - radius, py - radius, bottom],
                               atol=2e-3)
    np.testing.assert_allclose(np.asarray(hi) - base, [px + radius, py + radius, top],
                               atol=2e-3)


def test_each_container_has_its_camera_over_its_centre(cell):
    for cam, geom in zip(cell.cameras, cell.containers):
        np.testing.assert_allclose(cam.position[:2], geom.centre_world[:2], atol=1e-9)
    # The same view of each (same size): the same intrinsics.
    assert cell.camera_info(0)['k'] == cell.camera_info(1)['k']
    assert cell.camera_info(1)['frame_id'] == 'container_1_camera_optical_frame'


def _touching(cell, a, b, margin=0.0):
    return bool(pb.getClosestPoints(a, b, margin, physicsClientId=cell.world.client))


def test_containers_clear_of_the_conveyor_the_pedestal_and_each_other(cell):
    c0, c1 = cell.container_bodies
    for body in (c0, c1):
        # At least 2.5 cm from the belt and 10 cm from the pedestal.
        assert not _touching(cell, body, cell.conveyor.belt, 0.025)
        assert not _touching(cell, body, cell.arm.pedestal, 0.10)
    assert not _touching(cell, c0, c1, 0.4)
    # The arm waiting at the ready pose is in neither camera's view, nor touches a container.
    cell.arm.reset_joints(layout_mod.CellLayout().ready_q())
    assert not cell.arm_in_view(0) and not cell.arm_in_view(1)
    assert not any(_touching(cell, cell.arm.body, b) for b in (c0, c1))


def test_container_1_is_observed_by_its_own_camera():
    c = Cell(CellConfig(n_containers=2))
    try:
        spec = ParcelSpec.from_size('o1', (0.3, 0.3, 0.2))
        c.place_direct(spec, 1, np.array([0.6, 0.4, 0.1]), 0.0, np.random.default_rng(0))
        c.settle()
        assert c.outcomes()['o1']['status'] == 'placed'
        one = c.observe(1, (12, 8), 0.1).heights
        zero = c.observe(0, (12, 8), 0.1).heights
        assert np.nanmax(one) == pytest.approx(0.2, abs=0.02)
        assert np.nanmax(zero) < 0.02
    finally:
        c.close()


@pytest.mark.parametrize('centre', [(0.6, 0.4, 0.1), (0.1, 0.1, 0.6), (1.1, 0.7, 0.2)])
def test_a_plan_into_container_1_puts_the_tcp_over_its_target_in_the_world(cell, centre):
    layout = layout_mod.CellLayout.for_cell(2)
    config = planning.PickPlaceConfig(tcp_offset=layout.tcp_offset)
    h = 0.2
    plan = bench.plan_into(layout, config, np.array(centre), h, 0.0, container=1,
                           size=np.array([0.2, 0.2, h]))
    # PyBullet's own FK of the URDF at the place: the box top over container 1's target.
    cell.arm.reset_joints(plan.waypoints['place'])
    tcp, rotation = cell.arm.tcp_pose()
    target = cell.containers[1].to_world(np.array(centre) + [0.0, 0.0, h / 2])
    np.testing.assert_allclose(tcp, target, atol=1e-3)
    np.testing.assert_allclose(rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-3)
    assert cell.containers[1].inside(cell.containers[1].to_container(tcp)[None])[0]
    cell.arm.reset_joints(layout.ready_q())


def test_the_arm_places_a_parcel_in_container_1(cell):
    layout = layout_mod.CellLayout.for_cell(2)
    config = planning.PickPlaceConfig(tcp_offset=layout.tcp_offset)
    q0 = layout.ready_q()
    cell.arm.reset_joints(q0)
    size = (0.3, 0.2, 0.2)
    cell.spawn_at_pick(ParcelSpec.from_size('k1', size))
    cell.step(0.1)
    centre = np.array([0.5, 0.3, 0.1])
    plan = bench.plan_into(layout, config, centre, size[2], 0.0, container=1,
                           size=np.array(size), q_start=q0)
    report = cell.execute_plan('k1', plan, 1, centre, 0.0)
    assert report['grasped'] == 'k1'
    assert report['max_tracking_error'] < 0.05
    out = cell.outcomes()['k1']
    assert out['container'] == 1
    assert out['status'] == 'placed' and out['displacement'] < 0.02
    cell.remove_parcel('k1')


def test_more_containers_than_the_arm_reaches_are_refused():
    with pytest.raises(ValueError, match="out of the UR10's reach.*smaller containers"):
        CellConfig(n_containers=3)
    small = ContainerGeometry(0.6, 0.4, 0.4)
    cfg = CellConfig(n_containers=3, container=small)
    # The third behind the arm, its near wall 0.25 m from the base axis.
    assert cfg.container_geometry(2).origin == pytest.approx((-0.85, 0.0, 0.02))
