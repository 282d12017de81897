"""Arm mode: the UR10 follows a bpp_arm pick-and-place plan and the suction carries the box."""

import numpy as np
import pytest

from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.conveyor import ConveyorParams
from bpp_sim.physics.parcels import ParcelSpec
from bpp_sim.physics.placement import PlacementErrorModel

layout_mod = pytest.importorskip('bpp_arm.layout')
planning = pytest.importorskip('bpp_arm.planning')


@pytest.fixture(scope='module')
def cell():
    c = Cell(CellConfig(with_arm=True))
    yield c
    c.close()


def test_the_arm_picks_from_the_conveyor_and_places_in_the_container(cell):
    layout = layout_mod.CellLayout()
    q0 = layout.ready_q()
    cell.arm.reset_joints(q0)
    size = (0.3, 0.2, 0.2)
    cell.spawn_at_pick(ParcelSpec.from_size('p0', size))
    cell.step(0.1)
    centre = np.array([0.5, 0.3, 0.1])
    plan = planning.plan_pick_and_place(
        layout.pick_tcp(size[2]), layout.place_tcp(centre, size[2]), layout.place_yaw(0.0),
        box_height=size[2], obstacle_top_z=layout.obstacle_top_z(), q_start=q0,
        config=planning.PickPlaceConfig(tcp_offset=layout.tcp_offset))
    report = cell.execute_plan('p0', plan, 0, centre, 0.0)
    assert report['grasped'] == 'p0'
    assert report['max_tracking_error'] < 0.05
    out = cell.outcomes()['p0']
    assert out['status'] == 'placed' and out['displacement'] < 0.02
    names, q, _ = cell.joint_states()
    assert names[0] == 'shoulder_pan_joint'
    np.testing.assert_allclose(q, plan.trajectory.positions[-1], atol=0.02)


def test_suction_off_releases_and_nothing_is_grasped_out_of_reach(cell):
    assert cell.set_suction(False) is None
    # The cup is far above any parcel at the ready pose.
    cell.arm.reset_joints(layout_mod.CellLayout().ready_q(height=0.6))
    assert cell.set_suction(True) is None


def test_parcels_ride_the_belt_to_the_station():
    c = Cell(CellConfig(with_arm=True))
    params = c.conveyor.params
    assert params == ConveyorParams()
    body = c.spawn_at_pick(ParcelSpec.from_size('r0', (0.2, 0.2, 0.2)), ride=True)
    assert c.conveyor.at_station() is None
    for _ in range(int(params.length / params.speed / 0.1) + 2):
        c.conveyor.advance(0.1)
    assert c.conveyor.at_station() == body
    c.close()


def test_arm_calls_need_an_arm():
    c = Cell(CellConfig())
    with pytest.raises(RuntimeError, match='with_arm'):
        c.set_suction(True)
    c.close()


def test_fed_parcels_arrive_one_per_interval_and_queue():
    c = Cell(CellConfig(with_arm=True))
    params = c.conveyor.params
    c.feed_conveyor([ParcelSpec.from_size(f'q{i}', (0.3, 0.3, 0.2)) for i in range(3)])
    c.step(0.5)
    assert list(c.on_conveyor) == ['q0']
    c.step(params.interval)
    assert list(c.on_conveyor) == ['q0', 'q1']
    c.step(params.length / params.speed + 2 * params.interval)
    assert len(c.on_conveyor) == 3
    assert c.conveyor.at_station() == c.on_conveyor['q0'][1]
    pos, _ = c.world.poses([c.on_conveyor[i][1] for i in ('q0', 'q1', 'q2')])
    # Queued behind one another with the gap, never overlapping.
    assert (np.diff(pos[:, 0]) >= 0.3 + params.gap - 1e-6).all()
    with pytest.raises(ValueError, match='already'):
        c.feed_conveyor([ParcelSpec.from_size('q1', (0.2, 0.2, 0.2))])
    c.close()


@pytest.fixture(scope='module')
def ghost_cell():
    c = Cell(CellConfig(with_arm=True, arm_collisions=False))
    yield c
    c.close()


def _box_around_the_wrist(cell, box_id):
    """A parcel spawned around tool0 (overlapping the wrist links), then one collision pass."""
    import pybullet as pb
    cell.arm.reset_joints(layout_mod.CellLayout().ready_q())
    tcp, _ = cell.arm.tcp_pose()
    cell.spawn_at_pick(ParcelSpec.from_size(box_id, (0.3, 0.3, 0.3)))
    body = cell.on_conveyor[box_id][1]
    cell.world.set_pose(body, tcp + [0.0, 0.0, 0.1], [0, 0, 0, 1])
    pb.performCollisionDetection(physicsClientId=cell.world.client)
    contacts = cell.arm.contacts({body: box_id})
    cell.remove_parcel(box_id)
    return contacts


def test_arm_links_can_be_ghosts(cell, ghost_cell):
    assert any(c.endswith('->w0') for c in _box_around_the_wrist(cell, 'w0'))
    assert _box_around_the_wrist(ghost_cell, 'w1') == []


def test_suction_grips_anywhere_over_the_top_face_within_reach(ghost_cell):
    c = ghost_cell
    c.arm.reset_joints(layout_mod.CellLayout().ready_q(height=0.25))
    size = (0.3, 0.2, 0.2)
    c.spawn_at_pick(ParcelSpec.from_size('s0', size))
    assert c.at_pick_station() == 's0'
    body = c.on_conveyor['s0'][1]
    tcp, _ = c.arm.tcp_pose()

    def grip_at(dx, dy, gap):
        c.world.set_pose(body, tcp - [dx, dy, size[2] / 2 + gap], [0, 0, 0, 1])
        held = c.set_suction(True)
        if held is not None:
            assert c.held == held
            assert c.set_suction(False) == held
        return held

    reach = c.config.suction_reach
    assert grip_at(0.0, 0.0, 0.0) == 's0'
    assert grip_at(0.14, -0.09, 0.9 * reach) == 's0'   # near a corner of the 0.3 x 0.2 top
    assert grip_at(0.16, 0.0, 0.0) is None             # the cup is past the top's edge
    assert grip_at(0.0, 0.11, 0.0) is None
    assert grip_at(0.0, 0.0, 1.5 * reach) is None      # the top is too far below the cup
    c.remove_parcel('s0')
    assert 's0' not in c.on_conveyor and c.conveyor.queue == []


def test_the_servos_keep_the_joint_speed_limits(ghost_cell):
    from bpp_arm.kinematics import VELOCITY_LIMITS
    c = ghost_cell
    q0 = layout_mod.CellLayout().ready_q()
    c.arm.reset_joints(q0)
    c.set_joint_targets(q0 + np.array([0.0, 0.0, 0.0, 1.5, 1.5, 3.0]))
    fastest = np.zeros(6)
    for _ in range(60):
        c.step(c.world.params.time_step)
        fastest = np.maximum(fastest, np.abs(c.joint_states()[2]))
    assert fastest[5] > 0.5 * VELOCITY_LIMITS[5]  # it did move fast
    assert (fastest <= VELOCITY_LIMITS * 1.02).all(), fastest


def test_a_picked_parcel_is_filed_in_its_container_and_rests(ghost_cell):
    c = ghost_cell
    c.spawn_at_pick(ParcelSpec.from_size('f0', (0.2, 0.2, 0.2)))
    body = c.on_conveyor['f0'][1]
    c.world.set_pose(body, c.containers[0].to_world([0.3, 0.3, 0.1]), [0, 0, 0, 1])
    rec = c.file_parcel('f0', 0, np.array([0.3, 0.3, 0.1]), np.array([0, 0, 0, 1.0]))
    assert 'f0' in c.parcels and 'f0' not in c.on_conveyor and rec.container == 0
    np.testing.assert_allclose(rec.released_centre, [0.3, 0.3, 0.1], atol=1e-6)
    assert c.box_poses()[0] == ['f0']
    with pytest.raises(ValueError, match='already'):
        c.spawn_at_pick(ParcelSpec.from_size('f0', (0.2, 0.2, 0.2)))
    c.settle()
    assert c.resting(['f0']).tolist() == [True]
    assert c.outcomes()['f0']['status'] == 'placed'
    c.remove_parcel('f0')


def _drop_and_step(query_every: int | None) -> np.ndarray:
    """Four parcels dropped on each other, 1,500 steps; with query_every, the cell node's view
    query (arm_in_view) between steps, as its waits and decision images make it."""
    cell = Cell(CellConfig(with_arm=True))
    try:
        for i in range(4):
            spec = ParcelSpec.from_size(f'b{i}', (0.3, 0.2, 0.25), 1.0)
            cell.place_direct(spec, 0, np.array([0.2 + 0.1 * i, 0.2 + 0.12 * i, 0.3 + 0.3 * i]),
                              0.3 * i, np.random.default_rng(i))
        for n in range(1500):
            cell.step(cell.world.params.time_step)
            if query_every and n % query_every == 0:
                cell.arm_in_view(0)
        _, pos, quat = cell.box_poses()
        return np.concatenate([pos.ravel(), quat.ravel()])
    finally:
        cell.close()


def test_queries_between_steps_leave_the_physics_bit_for_bit_the_same():
    """Sync-mode runs are identical only if what the node asks the world (how often depends on
    the wall clock) never changes what the world does next."""
    reference = _drop_and_step(None)
    assert np.array_equal(reference, _drop_and_step(7))
    assert np.array_equal(reference, _drop_and_step(53))


def _place_by_the_arm_side_wall(cell, box_id, scene):
    """A 0.2 m box 1 cm from container 0's arm-side wall (where the straight plan's forearm
    passes through the wall's top), planned with or without the planning scene."""
    layout = layout_mod.CellLayout()
    q0 = layout.ready_q()
    cell.arm.reset_joints(q0)
    size = (0.2, 0.2, 0.2)
    cell.spawn_at_pick(ParcelSpec.from_size(box_id, size))
    cell.step(0.1)
    centre = np.array([0.60, 0.69, 0.10])   # y toward the arm: the wall at y = 0.8 m
    top, obstacles = layout.transfer_obstacles(0)
    plan = planning.plan_pick_and_place(
        layout.pick_tcp(size[2]), layout.place_tcp(centre, size[2] + 0.01),
        layout.place_yaw(0.0), box_height=size[2], obstacle_top_z=top, obstacles=obstacles,
        parcel_radius=0.15, q_start=q0,
        config=planning.PickPlaceConfig(tcp_offset=layout.tcp_offset), scene=scene,
        box_size=size)
    return plan, cell.execute_plan(box_id, plan, 0, centre, 0.0)


def test_colliding_links_are_counted_and_a_checked_plan_makes_no_contact(cell):
    collision = pytest.importorskip('bpp_arm.collision')
    # Unchecked: the forearm runs into the wall; the contact names the link and the container.
    _, report = _place_by_the_arm_side_wall(cell, 'w0', None)
    assert any(obstacle == 'container_0' for _, obstacle in report['arm_contacts'])
    assert all(link.endswith('_link') for link, _ in report['arm_contacts'])
    cell.remove_parcel('w0')
    # Checked: another IK branch clears the wall; the arm follows it without a contact.
    with collision.PlanningScene(layout_mod.CellLayout()) as scene:
        plan, report = _place_by_the_arm_side_wall(cell, 'w1', scene)
    assert plan.alternatives_tried >= 1
    assert report['arm_contacts'] == []
    assert report['max_tracking_error'] < 0.05
    assert cell.outcomes()['w1']['status'] == 'placed'
    cell.remove_parcel('w1')


def test_a_heavy_parcel_stays_on_its_grasp_through_the_transfer(cell):
    """A 9 kg parcel held by the cup keeps its pose in the tool frame to a few millimetres
    through a fast transfer and descend (the world solves harder while the arm holds one:
    with the resting world's 10 iterations it swung 57 mm off its grasp and brushed
    neighbours planned 2 cm away); the resting world's iterations come back on release."""
    import pybullet as pb

    layout = layout_mod.CellLayout()
    q0 = layout.ready_q()
    cell.arm.reset_joints(q0)
    size = (0.34, 0.38, 0.32)
    cell.spawn_at_pick(ParcelSpec.from_size('heavy', size, 9.055))
    cell.step(0.1)
    centre = np.array([0.32, 0.58, 0.54])
    plan = planning.plan_pick_and_place(
        layout.pick_tcp(size[2]), layout.place_tcp(centre, size[2] + 0.01),
        layout.place_yaw(np.pi / 2), box_height=size[2],
        obstacle_top_z=layout.obstacle_top_z(), q_start=q0,
        config=planning.PickPlaceConfig(tcp_offset=layout.tcp_offset))
    names = list(plan.trajectory.joint_names)
    order = [names.index(n) for n in cell.arm_joint_names]
    client, dt = cell.world.client, cell.world.params.time_step
    grip, slip, t = None, 0.0, 0.0
    while t < plan.suction_off_time:
        q, qd = plan.trajectory.state_at(t)
        cell.arm.set_joint_targets(np.asarray(q)[order], np.asarray(qd)[order])
        if grip is None and t >= plan.suction_on_time and cell.set_suction(True) == 'heavy':
            grip = 0
        cell.world.step(1)
        t += dt
        if grip is not None:
            tool = pb.getLinkState(cell.arm.body, cell.arm.tool0, computeForwardKinematics=True,
                                   physicsClientId=client)
            pos, _ = pb.getBasePositionAndOrientation(cell.arm.held, physicsClientId=client)
            rot = np.array(pb.getMatrixFromQuaternion(tool[5])).reshape(3, 3)
            in_tool = rot.T @ (np.asarray(pos) - np.asarray(tool[4]))
            grip = in_tool if isinstance(grip, int) else grip
            slip = max(slip, float(np.linalg.norm(in_tool - grip)))
    assert grip is not None and slip < 0.008
    assert cell.set_suction(False) == 'heavy'
    cell.remove_parcel('heavy')


def test_the_suction_tool_collides_and_the_ready_pose_clears_the_tallest_parcel():
    from bpp_arm.urdf import TOOL_LINK
    c = Cell(CellConfig(with_arm=True))
    try:
        layout = layout_mod.CellLayout()
        assert c.arm.link_names[c.arm.tool] == TOOL_LINK
        # The tallest parcel the container takes rides into the station under the waiting arm.
        tall = layout.container_size[2] - 0.01
        c.feed_conveyor([ParcelSpec.from_size('tall', (0.3, 0.3, tall))])
        c.step(12.0)
        assert c.at_pick_station() == 'tall'
        assert not c.arm_contacts()
        names, q, _ = c.joint_states()
        np.testing.assert_allclose(q, layout.ready_q(), atol=0.01)
        # The tool is a body: held 5 cm into the parcel's top, it is pushed off it (a ghost
        # tool would stay inside), and the parcel on the belt is not counted as a contact.
        pick = layout.ready_q(height=tall - 0.05)
        c.arm.reset_joints(pick)
        c.step(0.3)
        tcp, _ = c.arm.tcp_pose()
        _, pos, _ = c.box_poses(['tall'], conveyor=True)
        assert tcp[2] - (pos[0][2] + tall / 2) > -0.01 or \
            np.hypot(*(tcp[:2] - pos[0][:2])) > 0.1
    finally:
        c.close()


def test_the_arm_waits_over_the_tallest_parcel_of_its_own_containers():
    from bpp_sim.physics.containers import ContainerGeometry
    c = Cell(CellConfig(with_arm=True, n_containers=3,
                        container=ContainerGeometry(0.6, 0.4, 0.4)))
    try:
        small = layout_mod.CellLayout.for_cell(3, (0.6, 0.4, 0.4)).ready_q()
        np.testing.assert_allclose(c.arm.ready, small, atol=1e-9)
        _, q, _ = c.joint_states()
        np.testing.assert_allclose(q, small, atol=1e-3)
        tcp, _ = c.arm.tcp_pose()
        # The cup 5 cm over a 0.4 m parcel on the belt, lower than over the default's 0.8 m.
        assert not np.allclose(small, layout_mod.CellLayout().ready_q(), atol=0.05)
        belt = tcp[2] - 0.45
        big = Cell(CellConfig(with_arm=True))
        try:
            assert big.arm.tcp_pose()[0][2] - belt == pytest.approx(0.85, abs=1e-3)
        finally:
            big.close()
    finally:
        c.close()


def _place_onto_a_hidden_slab(cell, box_id, execution):
    """A 0.2 m box planned onto the empty floor where a 5 cm slab nobody saw stands: the
    parcel meets the slab 4 cm above its planned place (released 1 cm above its rest)."""
    layout = layout_mod.CellLayout()
    q0 = layout.ready_q()
    cell.arm.reset_joints(q0)
    slab = f'{box_id}-slab'
    cell.place_direct(ParcelSpec.from_size(slab, (0.4, 0.4, 0.05)), 0,
                      np.array([0.5, 0.3, 0.025]), 0.0, np.random.default_rng(0),
                      error=PlacementErrorModel(position_sigma=0.0, yaw_sigma=0.0,
                                                release_height=0.0))
    cell.settle()
    size = (0.3, 0.2, 0.2)
    cell.spawn_at_pick(ParcelSpec.from_size(box_id, size))
    cell.step(0.1)
    centre = np.array([0.5, 0.3, 0.1])   # on the floor, as an empty map says
    config = planning.PickPlaceConfig(tcp_offset=layout.tcp_offset)
    plan = planning.plan_pick_and_place(
        layout.pick_tcp(size[2]), layout.place_tcp(centre, size[2] + 0.01),
        layout.place_yaw(0.0), box_height=size[2], obstacle_top_z=layout.obstacle_top_z(),
        q_start=q0, config=config)
    report = cell.execute_plan(box_id, plan, 0, centre, 0.0, execution, config)
    return plan, report, slab


def test_a_tracked_place_lets_go_on_an_early_touch_down_and_retreats():
    execution = pytest.importorskip('bpp_arm.execution')
    settings = execution.ExecutionSettings()
    cell = Cell(CellConfig(with_arm=True))   # an empty container: nothing but the slab
    plan, report, slab = _place_onto_a_hidden_slab(cell, 't0', settings)
    assert report['touchdown'] and report['failure'] == '', report
    assert report['grasped'] == 't0' and report['settle'] is not None
    out = cell.outcomes()['t0']
    assert out['status'] == 'placed', out
    # It rests on the slab, let go about where it met it; the arm went home.
    assert cell.parcels['t0'].container == 0
    _, q, _ = cell.joint_states()
    np.testing.assert_allclose(q, plan.waypoints['end'], atol=0.02)
    assert report['max_tracking_error'] < settings.tracking_tolerance
    cell.remove_parcel('t0')
    cell.remove_parcel(slab)
    # Followed blindly, the same place pushes the parcel down into the slab: the arm lags
    # past the contact tolerance, which the tracked place never lets it do for long.
    _, rigid, slab = _place_onto_a_hidden_slab(cell, 't1', None)
    assert not rigid['touchdown'] and rigid['max_tracking_error'] > settings.contact_tolerance
    cell.close()
