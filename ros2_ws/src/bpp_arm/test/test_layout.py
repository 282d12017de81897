"""The cell's layout (bpp_arm.layout): one container beside the arm, a second one mirrored on
the arm's -y side, every frame's origin in the corner far from the arm, both in reach; more
than the UR10 reaches is a clear error."""

import math

import numpy as np
import pytest

from bpp_arm.layout import (ARM_TO_CONTAINER, BASE_IN_WORLD, CellLayout, container_frame_index,
                            container_frames, container_frames_world, container_origins,
                            container_poses_in_base, MIN_REACH, world_pose_in_base)


def test_one_container_beside_the_arm_its_origin_in_the_far_corner():
    # bpp_sim builds its world from these numbers: the frame's origin is the inner floor
    # corner away from the arm at the conveyor's end, the frame turned by pi (x along world
    # -x, y toward the arm).
    assert container_frames_world(1) == ((0.6, 1.25, 0.02, math.pi),)
    assert container_origins(1) == ((0.6, 1.25, 0.02),)
    assert CellLayout().container_poses == (pytest.approx((0.6, 1.05, -0.85, math.pi)),)
    assert CellLayout.for_cell(1) == CellLayout()
    assert world_pose_in_base() == pytest.approx((0.0, -0.2, -0.87, 0.0), abs=1e-15)
    # Any size: centred on the base in x, the near wall 0.25 m from it, the floor on the ground.
    for size in [(0.8, 0.8, 0.8), (0.6, 0.4, 0.5), (2.0, 1.5, 1.0)]:
        origin, = container_origins(1, size, 0.03)
        assert origin == pytest.approx((size[0] / 2, 0.45 + size[1], 0.03))
    # The same inner footprint as a yaw-0 frame at the near corner would have.
    lo, hi = CellLayout().footprint(0)
    np.testing.assert_allclose(lo, [-0.62, 0.23], atol=1e-12)
    np.testing.assert_allclose(hi, [0.62, 1.07], atol=1e-12)


def test_every_frame_starts_far_from_the_arm_and_points_toward_it():
    layout = CellLayout.for_cell(2)
    length, width, _ = layout.container_size
    for k in range(2):
        # The origin's side of the container is the far one: y = 0 is further from the
        # base axis than y = width, at every x.
        for x in (0.0, length / 2, length):
            far, near = layout.container_to_base(np.array([[x, 0.0, 0.0], [x, width, 0.0]]), k)
            assert abs(far[1]) == pytest.approx(ARM_TO_CONTAINER + width)
            assert abs(near[1]) == pytest.approx(ARM_TO_CONTAINER)


def test_two_containers_mirror_each_other_across_the_arm():
    (x0, y0, z0), (x1, y1, z1) = container_origins(2)
    assert (x0, y0, z0) == pytest.approx((0.6, 1.25, 0.02))
    assert (x1, y1, z1) == pytest.approx((-0.6, -0.85, 0.02))
    base_y = BASE_IN_WORLD[1]
    width = 0.8
    # Each 0.25 m from the base axis, on either side; container 0 turned by pi.
    assert y0 - width - base_y == pytest.approx(ARM_TO_CONTAINER)
    assert base_y - (y1 + width) == pytest.approx(ARM_TO_CONTAINER)
    poses = container_poses_in_base(2)
    assert poses[0] == pytest.approx((0.6, 1.05, -0.85, math.pi))
    assert poses[1] == pytest.approx((-0.6, -1.05, -0.85, 0.0))
    layout = CellLayout.for_cell(2)
    assert layout.n_containers == 2 and layout.container_poses == poses
    assert set(layout.frames()) == {'container_0', 'container_1', 'world'}


def test_both_containers_are_in_reach_and_apart():
    layout = CellLayout.for_cell(2)
    for k in range(2):
        assert layout.reach(k) > 0.99
    (lo0, hi0), (lo1, hi1) = layout.footprint(0), layout.footprint(1)
    # The outer walls: 0.46 m apart, the arm's pedestal between them.
    assert lo0[1] - hi1[1] == pytest.approx(2 * (ARM_TO_CONTAINER - 0.02))
    assert lo0[0] == lo1[0] == pytest.approx(-0.62)
    # Neither reaches the pick station's side: the conveyor starts 0.3 m short of the station
    # (bpp_sim.physics.conveyor), 3 cm beyond the walls; bpp_sim tests the bodies themselves.
    pick_x = layout.pick_station[0]
    assert max(hi0[0], hi1[0]) < pick_x - 0.3


def test_more_containers_than_the_ur10_reaches_is_a_clear_error():
    with pytest.raises(ValueError, match=r"container 2 .*out of the UR10's reach.*smaller"):
        container_origins(3)
    with pytest.raises(ValueError, match='places for 3 containers'):
        container_origins(4)
    with pytest.raises(ValueError, match='overlap container 0.*smaller'):
        container_origins(3, (0.8, 0.8, 0.8))
    with pytest.raises(ValueError, match='>= 1'):
        container_origins(0)


def test_three_small_containers_fit_as_the_error_says():
    size = (0.6, 0.4, 0.4)
    layout = CellLayout.for_cell(3, size)
    # What the error message promises: 100% in all three places.
    assert [layout.reach(k) for k in range(3)] == [1.0, 1.0, 1.0]
    assert layout.reach(2) >= MIN_REACH
    x2, y2, _ = container_origins(3, size)[2]
    assert container_frames_world(3, size)[2][3] == 0.0   # x toward the arm
    assert x2 + size[0] == pytest.approx(BASE_IN_WORLD[0] - ARM_TO_CONTAINER)
    assert y2 + size[1] / 2 == pytest.approx(BASE_IN_WORLD[1])


def test_methods_take_the_container_index():
    layout = CellLayout.for_cell(2)
    top = np.array([0.6, 0.4, 0.3])
    np.testing.assert_allclose(layout.container_to_base(top, 1), [0.0, -0.65, -0.55])
    np.testing.assert_allclose(layout.place_tcp(top, 0.2, 1), [0.0, -0.65, -0.45])
    assert layout.wall_top_z(1) == pytest.approx(-0.05)
    assert layout.obstacle_top_z(np.full((4, 4), 0.9), 1) == pytest.approx(0.05)
    assert layout.container_at([0.0, -0.65, 0.0]) == 1
    assert layout.container_at([0.0, 0.65, 0.0]) == 0
    assert layout.container_at([0.95, 0.0, 0.0]) is None
    with pytest.raises(ValueError, match='container 2 does not exist'):
        layout.place_tcp(top, 0.2, 2)


def test_transfer_obstacles_name_every_container():
    layout = CellLayout.for_cell(2)
    top, obstacles = layout.transfer_obstacles(1, heightmaps=[np.full((2, 2), 0.95), None])
    assert [o.name for o in obstacles] == ['container_0', 'container_1']
    assert top == pytest.approx(layout.wall_top_z(1))
    # Container 0's stack stands above its walls: its top, where the parcel passes over it.
    assert obstacles[0].top_z == pytest.approx(-0.85 + 0.95)
    lo, hi = obstacles[1].lo, obstacles[1].hi
    assert lo == pytest.approx((-0.62, -1.07)) and hi == pytest.approx((0.62, -0.23))
    # A place in no container's frame: every container's top all the way.
    assert layout.transfer_obstacles(None)[0] == pytest.approx(-0.05)


def test_container_frames_come_from_a_frame_table():
    assert container_frame_index('container_12') == 12
    assert container_frame_index('container_0_camera_optical_frame') is None
    assert container_frame_index('world') is None
    table = {'world': [0, 0, 0, 0], 'container_1': [1, 2, 3, 0], 'container_0': [4, 5, 6, 0]}
    assert container_frames(table) == ((4.0, 5.0, 6.0, 0.0), (1.0, 2.0, 3.0, 0.0))
    with pytest.raises(ValueError, match='container_0 .. container_<N-1>'):
        container_frames({'container_1': [0, 0, 0, 0]})
    with pytest.raises(ValueError, match='none'):
        container_frames({'world': [0, 0, 0, 0]})


def test_a_turned_container_keeps_its_footprint_and_yaw():
    layout = CellLayout(container_poses=[(0.5, 0.0, -0.85, math.pi / 2)])
    lo, hi = layout.footprint(0)
    np.testing.assert_allclose(lo, [0.5 - 0.8 - 0.02, -0.02], atol=1e-12)
    np.testing.assert_allclose(hi, [0.52, 1.22], atol=1e-12)
    assert layout.place_yaw(0.1) == pytest.approx(0.1 + math.pi / 2)


def test_bad_poses_are_named():
    with pytest.raises(ValueError, match='container_poses'):
        CellLayout(container_poses=[(0.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match='container_poses'):
        CellLayout(container_poses=[])
    with pytest.raises(ValueError, match='container_size'):
        CellLayout(container_size=(1.0, 0.0, 1.0))


def test_a_moved_cell_moves_every_layout_built_after_it():
    from bpp_arm import layout
    before = CellLayout.for_cell(1).container_poses[0]
    try:
        layout.move_cell(ARM_TO_CONTAINER - 0.1, 0.2)
        after = CellLayout.for_cell(1).container_poses[0]
        # Container 0 stands on +y: its frame (the far corner) 0.1 m nearer the base axis,
        # and 0.2 m lower in base, the base standing higher.
        assert after[1] == pytest.approx(before[1] - 0.1)
        assert after[2] == pytest.approx(before[2] - 0.2)
        with pytest.raises(ValueError, match='arm_to_container'):
            layout.move_cell(-1.0)
    finally:
        layout.move_cell(ARM_TO_CONTAINER, -(layout.BASE_IN_WORLD[2] - BASE_IN_WORLD[2]))
    assert CellLayout.for_cell(1).container_poses[0] == pytest.approx(before)
