"""Collision-checked planning: the planning scene (bpp_arm.collision) and the planner's
alternatives (bpp_arm.planning) in the cell's two-container layout."""

import numpy as np
from hypothesis import given, settings, strategies as st
import pytest

import pybullet as pb

from bpp_arm.collision import (_quats_from_matrices, MOVING_LINKS, PARCEL, PlanningScene,
                               stack_boxes, TOOL)
from bpp_arm.kinematics import link_frames
from bpp_arm.layout import CellLayout
from bpp_arm.planning import (CollisionError, parcel_modes, PHASES, PickPlaceConfig,
                              plan_pick_and_place, PlanningError)

LAYOUT = CellLayout.for_cell(2)
CFG = PickPlaceConfig(tcp_offset=LAYOUT.tcp_offset)


@pytest.fixture(scope='module')
def scene():
    s = PlanningScene(LAYOUT)
    yield s
    s.close()


def _plan(centre, size, k=0, stacks=None, scene=None, yaw=0.0):
    centre = np.asarray(centre, float)
    top, obstacles = LAYOUT.transfer_obstacles(k, stacks)
    return plan_pick_and_place(
        LAYOUT.pick_tcp(size[2]), LAYOUT.place_tcp(centre, size[2] + 0.01, k),
        LAYOUT.place_yaw(yaw, k), box_height=size[2], obstacle_top_z=top,
        obstacles=obstacles, parcel_radius=0.5 * float(np.hypot(size[0], size[1])),
        q_start=LAYOUT.ready_q(), config=CFG, scene=scene, box_size=size)


def _clear(scene, plan, size):
    return scene.check(plan.trajectory.positions, size, parcel_modes(plan), every=True) is None


def _cover(shape, boxes) -> np.ndarray:
    """The height of the boxes' union over each cell."""
    top = np.zeros(shape)
    for x0, y0, x1, y1, z in boxes:
        top[x0:x1, y0:y1] = np.maximum(top[x0:x1, y0:y1], z)
    return top


def test_stack_boxes_cover_the_map_with_few_boxes():
    h = np.zeros((6, 5))
    h[1:4, 1:3] = 0.2
    h[4, 0:5] = 0.5
    boxes = stack_boxes(h, 0.1)
    assert len(boxes) == 2
    assert _cover(h.shape, boxes) == pytest.approx(h)


def test_stack_boxes_take_a_flat_top_read_millimetres_apart_as_one_box():
    rng = np.random.default_rng(3)
    h = np.zeros((40, 30))
    h[5:25, 4:20] = 0.30 + rng.uniform(-0.004, 0.004, (20, 16))
    exact = stack_boxes(h, 0.01, 0.01)
    merged = stack_boxes(h, 0.01, 0.01, tolerance=0.01)
    assert len(merged) == 1 and len(exact) > 1
    assert merged[0][:4] == (5, 4, 25, 20) and merged[0][4] == pytest.approx(0.31)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.0, 0.01, 0.03]))
def test_stack_boxes_never_leave_a_cell_lower_nor_raise_it_past_the_tolerance(seed, tol):
    rng = np.random.default_rng(seed)
    h = np.zeros((24, 18))
    for _ in range(rng.integers(1, 8)):
        x, y = rng.integers(0, 20), rng.integers(0, 14)
        dx, dy = rng.integers(1, 10), rng.integers(1, 10)
        h[x:x + dx, y:y + dy] = np.maximum(h[x:x + dx, y:y + dy], rng.uniform(0.02, 0.6))
    h += np.where(h > 0, rng.uniform(0.0, 0.006, h.shape), 0.0)
    step = 0.01
    q = np.ceil(h / step - 1e-6) * step
    top = _cover(h.shape, stack_boxes(h, 0.1, step, tol))
    assert np.all(top >= q - 1e-9)
    assert np.all(top <= q + tol + 1e-9)
    assert np.all(top[q == 0] == 0)


def test_the_scene_holds_every_container_the_conveyor_and_the_pedestal(scene):
    names = {part[0] for part in scene._parts}
    for k in range(LAYOUT.n_containers):
        assert {f'container_{k} floor', f'container_{k} wall y-',
                f'container_{k} wall y+'} <= names
    assert {'conveyor', 'pedestal', 'floor'} <= names
    # The wall of each container next to the arm is the one facing the base.
    # Every frame's y points toward the arm (bpp_arm.layout): its y+ wall.
    assert scene._arm_side == {'container_0 wall y+', 'container_1 wall y+'}


def _obstacles_at(scene, points) -> list[set[str]]:
    """The scene's obstacles touching a 1 mm ball at each point (base frame)."""
    c = scene.client
    ball = pb.createMultiBody(0.0, pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.001,
                                                           physicsClientId=c),
                              physicsClientId=c)
    found = []
    try:
        for point in points:
            pb.resetBasePositionAndOrientation(ball, list(point), [0, 0, 0, 1],
                                               physicsClientId=c)
            found.append({scene.obstacles[body] for body in scene.obstacles
                          if pb.getClosestPoints(ball, body, 0.0, physicsClientId=c)})
    finally:
        pb.removeBody(ball, physicsClientId=c)
    return found


def test_every_box_of_a_stack_of_many_is_an_obstacle(scene):
    # PyBullet keeps only 16 shapes of one compound: a stack of 40 boxes (a staircase) must
    # still have every step in the scene.
    heights = np.zeros((120, 80))
    for x in range(40):
        heights[2 + 2 * x:4 + 2 * x, 10:30] = 0.05 + 0.025 * x
    scene.set_stack(heights, 0.01, 0)
    boxes = scene._stack_boxes[0]
    assert len(boxes) > 32
    # A point 1 cm under each box's top, in its middle (container 0's frame -> base).
    inside = [((x0 + x1) / 2 * 0.01, (y0 + y1) / 2 * 0.01, top - 0.01)
              for x0, y0, x1, y1, top in boxes]
    found = _obstacles_at(scene, LAYOUT.container_to_base(np.array(inside), 0))
    scene.set_stacks(None)
    assert all('container_0 stack' in f for f in found), \
        [b for b, f in zip(boxes, found) if 'container_0 stack' not in f]


def test_every_part_of_a_three_container_cell_is_an_obstacle():
    layout = CellLayout.for_cell(3, container_size=(0.6, 0.4, 0.4))
    with PlanningScene(layout) as s:
        assert len(s._parts) > 16
        found = _obstacles_at(s, [part[1] for part in s._parts])
    assert all(f == {'cell'} for f in found), \
        [part[0] for part, f in zip(s._parts, found) if f != {'cell'}]


@pytest.mark.parametrize('k', [0, 1])
def test_a_plan_found_clears_the_arm_side_wall_the_first_plan_sweeps_through(scene, k):
    # A low box 11 cm from the arm-side wall: the straight plan's forearm passes through the
    # wall's top; another IK branch with a higher transfer clears every sample.
    scene.set_stacks(None)
    size = (0.2, 0.2, 0.2)
    centre = (0.60, 0.69, 0.1)
    first = _plan(centre, size, k)
    hit = scene.check(first.trajectory.positions, size, parcel_modes(first))
    assert hit is not None and hit.obstacle == f'container_{k} wall y+ (arm side)'
    plan = _plan(centre, size, k, scene=scene)
    assert plan.alternatives_tried >= 1
    assert _clear(scene, plan, size)


def test_the_plan_clears_a_stack_beside_the_place(scene):
    heights = np.zeros((120, 80))
    heights[:, 50:] = 0.3        # the arm's side of container 0
    scene.set_stack(heights, 0.01, 0)
    size = (0.2, 0.2, 0.2)
    plan = _plan((0.6, 0.2, 0.1), size, stacks=[heights, None], scene=scene)
    assert _clear(scene, plan, size)
    scene.set_stacks(None)


def test_no_plan_is_a_collision_error_naming_link_and_obstacle(scene):
    # A tall parcel low in the corner by the arm: the forearm cannot get past the wall.
    scene.set_stacks(None)
    with pytest.raises(CollisionError) as err:
        _plan((1.10, 0.705, 0.16), (0.17, 0.16, 0.32), scene=scene, yaw=np.pi / 2)
    assert isinstance(err.value, PlanningError)
    assert err.value.link in MOVING_LINKS + (TOOL, PARCEL)
    assert err.value.obstacle and err.value.phase in PHASES
    assert err.value.link in str(err.value) and err.value.obstacle in str(err.value)
    # Every alternative was tried; those that come past the wall's top put a link on it.
    assert len(err.value.tried) >= 10
    assert any('container_0 wall y+ (arm side)' in why for _, why in err.value.tried)


def test_a_start_in_collision_goes_straight_up_out_of_it_first(scene):
    # Where a failed goal can leave the arm: set down low in a pit of a 0.4 m stack (the
    # stack all round the box's footprint), the wrist inside the stack.
    from bpp_arm.kinematics import forward
    scene.set_stacks(None)
    size, centre = (0.2, 0.2, 0.1), (0.6, 0.4, 0.05)
    down = _plan(centre, size, scene=scene)
    t_end = dict((n, e) for n, _, e in down.phases)['descend']
    q_low = down.trajectory.positions[np.searchsorted(down.trajectory.t, t_end)]
    heights = np.full((120, 80), 0.4)
    heights[50:70, 30:50] = 0.0
    scene.set_stack(heights, 0.01, 0)
    try:
        assert scene.check(q_low[None]) is not None          # it starts in collision
        top, obstacles = LAYOUT.transfer_obstacles(0, [heights, None])
        plan = plan_pick_and_place(
            LAYOUT.pick_tcp(0.2), LAYOUT.place_tcp(np.array([0.2, 0.2, 0.5]), 0.21, 0), 0.0,
            box_height=0.2, obstacle_top_z=top, obstacles=obstacles, parcel_radius=0.15,
            q_start=q_low, q_end=LAYOUT.ready_q(), config=CFG, scene=scene,
            box_size=(0.2, 0.2, 0.2))
        q = plan.trajectory.positions
        assert plan.variant.startswith('straight up') and np.allclose(q[0], q_low)
        # The TCP rises at the place's x, y until it is above the stack, and from the first
        # sample clear of the scene on nothing touches anything.
        pose = forward(q, 'ur10')
        tcp = pose[:, :3, 3] + LAYOUT.tcp_offset * pose[:, :3, 2]
        above = int(np.argmax(tcp[:, 2] > scene.top_z()))
        assert above > 0 and np.abs(tcp[:above, :2] - tcp[0, :2]).max() < 0.005
        first = next(i for i in range(len(q)) if scene.check(q[i:i + 1]) is None)
        assert scene.check(q[first:], (0.2, 0.2, 0.2), parcel_modes(plan)[first:]) is None
        assert plan.suction_on_time > plan.phases[0][1] and plan.phases[0][0] == 'approach'
    finally:
        scene.set_stacks(None)


def test_no_plan_over_a_tall_stack_names_the_stack(scene):
    heights = np.zeros((120, 80))
    heights[:, 35:] = 0.6        # the arm's side of container 1 (its y+ half)
    scene.set_stack(heights, 0.01, 1)
    with pytest.raises(CollisionError) as err:
        _plan((0.6, 0.15, 0.05), (0.2, 0.2, 0.1), k=1, stacks=[None, heights], scene=scene)
    assert err.value.obstacle.startswith('container_1 stack')
    scene.set_stacks(None)


def test_the_held_parcel_is_checked_against_the_arm_s_own_links(scene):
    # The straight plan to the corner by the arm folds the arm over its upper arm in the
    # transfer: the tall parcel hanging under the cup meets the upper arm.
    scene.set_stacks(None)
    size = (0.17, 0.16, 0.32)
    first = _plan((1.10, 0.705, 0.16), size, yaw=np.pi / 2)
    hit = scene.check(first.trajectory.positions, size, parcel_modes(first))
    assert hit is not None
    assert (hit.body, hit.obstacle) == (PARCEL, "arm's upper_arm_link")


def test_plans_without_a_scene_are_unchanged(scene):
    # The scene only adds a check (and alternatives when it fails): a plan that clears it is
    # the plan made without it.
    size = (0.2, 0.2, 0.2)
    a = _plan((0.6, 0.4, 0.1), size)
    b = _plan((0.6, 0.4, 0.1), size, scene=scene)
    assert b.alternatives_tried == 0
    np.testing.assert_array_equal(a.trajectory.positions, b.trajectory.positions)


def test_quaternions_of_many_rotations_are_pybullet_s():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(200, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]
    # The four branches of the formula: trace > 0 and each diagonal entry largest.
    rots = np.concatenate([q, [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]),
                               np.diag([-1.0, -1, 1])]])
    for r, quat in zip(rots, _quats_from_matrices(rots)):
        back = np.array(pb.getMatrixFromQuaternion(quat.tolist())).reshape(3, 3)
        np.testing.assert_allclose(back, r, atol=1e-9)
        assert abs(np.linalg.norm(quat) - 1) < 1e-12


def test_the_bound_on_the_parcel_against_the_arm_never_hides_a_touch(scene):
    # check() queries the held parcel against the arm's own links only where the spheres
    # around the links say it may touch: wherever PyBullet finds a touch, they must too.
    rng = np.random.default_rng(5)
    c = scene.client
    touching = 0
    for _ in range(400):
        q = rng.uniform(-np.pi, np.pi, 6)
        size = tuple(rng.uniform(0.05, 0.6, 3))
        offset = tuple(rng.uniform(-0.1, 0.1, 2))
        frames = link_frames(q[None])
        pose = frames[0, 5]
        centre = scene.parcel_centres(frames[:, 5], size[2], offset)[0]
        may = scene._may_touch_own_links(frames, centre[None], np.asarray(size) / 2)[0]
        scene.set_joints(q)
        body = scene._parcel(size)
        pb.resetBasePositionAndOrientation(body, centre.tolist(), _quats_from_matrices(
            pose[None, :3, :3])[0].tolist(), physicsClientId=c)
        touch = any(pt[4] in scene._self_links and pt[8] < 0.0
                    for pt in pb.getClosestPoints(body, scene.arm, 0.0, physicsClientId=c))
        pb.resetBasePositionAndOrientation(body, [0, 0, -50], [0, 0, 0, 1], physicsClientId=c)
        touching += touch
        assert may or not touch, (q, size, offset)
    assert touching > 20   # the draw reaches the touching poses the bound must keep
