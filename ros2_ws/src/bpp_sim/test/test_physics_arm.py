"""Arm mode: the UR10 follows a bpp_arm pick-and-place plan and the suction carries the box."""

import numpy as np
import pytest

from bpp_sim.physics.cell import Cell, CellConfig
from bpp_sim.physics.conveyor import ConveyorParams
from bpp_sim.physics.parcels import ParcelSpec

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
