"""Pick-and-place planning and ruckig timing: geometry, limits, failures."""

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from bpp_arm.kinematics import forward, HOME
from bpp_arm.layout import CellLayout
from bpp_arm.planning import (
    obstacle_top_from_heightmap, PHASES, PickPlaceConfig, plan_pick_and_place, PlanningError,
)
from bpp_arm.timing import check_limits, MotionLimits, time_joint_motion, time_path

LAYOUT = CellLayout()
CONFIG = PickPlaceConfig(tcp_offset=0.1)
LIMITS = CONFIG.limits()
PICK = np.array([0.95, 0.0, 0.1])
PLACE = np.array([-0.2, 0.6, -0.6])


def tcp_positions(plan, cfg=CONFIG):
    poses = forward(plan.trajectory.positions, cfg.robot)
    return poses[:, :3, 3] + cfg.tcp_offset * poses[:, :3, 2], poses


def samples_in(plan, phase):
    start, end = {n: (a, b) for n, a, b in plan.phases}[phase]
    t = plan.trajectory.t
    return (t >= start - 1e-9) & (t <= end + 1e-9)


@pytest.fixture(scope='module')
def plan():
    return plan_pick_and_place(PICK, PLACE, 0.5, box_height=0.2, obstacle_top_z=-0.05,
                               q_start=LAYOUT.ready_q(), config=CONFIG)


def test_phases_in_order_and_contiguous(plan):
    assert [p[0] for p in plan.phases] == list(PHASES)
    assert plan.phases[0][1] == 0.0
    for (_, _, end), (_, start, _) in zip(plan.phases, plan.phases[1:]):
        assert start == pytest.approx(end)
    assert plan.phases[-1][2] == pytest.approx(plan.duration)
    assert plan.phase_at(plan.suction_on_time + 1e-6) == 'pick'
    assert plan.phase_at(plan.suction_off_time + 1e-6) == 'release'
    assert plan.phase_at(plan.duration + 1.0) == 'done'


def test_tcp_passes_through_pick_and_place(plan):
    tcp, poses = tcp_positions(plan)
    t = plan.trajectory.t
    at_pick = np.argmin(np.abs(t - plan.suction_on_time))
    at_place = np.argmin(np.abs(t - plan.suction_off_time))
    np.testing.assert_allclose(tcp[at_pick], PICK, atol=1e-4)
    np.testing.assert_allclose(tcp[at_place], PLACE, atol=1e-4)
    # Tool straight down at both; the place yaw is 0.5 either way round (box symmetry).
    np.testing.assert_allclose(poses[at_place, :3, 2], [0, 0, -1], atol=1e-6)
    yaw = math.atan2(poses[at_place, 1, 0], poses[at_place, 0, 0])
    assert math.isclose(math.cos(2 * (yaw - 0.5)), 1.0, abs_tol=1e-6)


@pytest.mark.parametrize('yaw', [0.5, 0.5 + math.pi / 2])
def test_a_grasp_off_the_centre_sets_the_parcel_centre_on_the_place(yaw):
    # The cup holds the parcel 4 cm along its x and 2 cm along its y off its top-face centre:
    # it picks there, and wherever the tool turns (either way round) the parcel's centre ends
    # on place_tcp.
    grasp, pick_yaw = (0.04, -0.02), 0.0
    plan = plan_pick_and_place(PICK, PLACE, yaw, pick_yaw=pick_yaw, box_height=0.2,
                               obstacle_top_z=-0.05, q_start=LAYOUT.ready_q(), config=CONFIG,
                               grasp_offset=grasp)
    tcp, poses = tcp_positions(plan)
    t = plan.trajectory.t

    def turned(v):
        return np.array([math.cos(v) * grasp[0] - math.sin(v) * grasp[1],
                         math.sin(v) * grasp[0] + math.cos(v) * grasp[1], 0.0])
    at_pick = np.argmin(np.abs(t - plan.suction_on_time))
    at_place = np.argmin(np.abs(t - plan.suction_off_time))
    np.testing.assert_allclose(tcp[at_pick], PICK + turned(pick_yaw), atol=1e-4)
    # The parcel turns with the tool: its yaw at the place is the tool's turn from the pick.
    tool_yaw = [math.atan2(poses[i, 1, 0], poses[i, 0, 0]) for i in (at_pick, at_place)]
    parcel_yaw = pick_yaw + tool_yaw[1] - tool_yaw[0]
    assert math.isclose(math.cos(2 * (parcel_yaw - yaw)), 1.0, abs_tol=1e-6)
    np.testing.assert_allclose(tcp[at_place] - turned(parcel_yaw), PLACE, atol=1e-4)


def test_trajectory_within_limits_and_ends_at_rest(plan):
    report = check_limits(plan.trajectory, LIMITS)
    assert report.ok, report.violations
    tr = plan.trajectory
    assert np.all(np.diff(tr.t) > 0)
    np.testing.assert_allclose(tr.velocities[-1], 0.0)
    np.testing.assert_allclose(tr.positions[0], LAYOUT.ready_q())
    np.testing.assert_allclose(tr.positions[-1], LAYOUT.ready_q())


def test_velocities_integrate_to_positions(plan):
    # The sampled velocities are the derivative of the sampled positions (trapezoid rule).
    tr = plan.trajectory
    dt = np.diff(tr.t)[:, None]
    predicted = tr.positions[:-1] + 0.5 * (tr.velocities[:-1] + tr.velocities[1:]) * dt
    assert np.abs(predicted - tr.positions[1:]).max() < 2e-3
    predicted_v = tr.velocities[:-1] + 0.5 * (tr.accelerations[:-1] + tr.accelerations[1:]) * dt
    assert np.abs(predicted_v - tr.velocities[1:]).max() < 0.05


@pytest.mark.parametrize('phase', ['lift', 'descend', 'retreat'])
def test_straight_segments_are_vertical_lines(plan, phase):
    tcp, poses = tcp_positions(plan)
    sel = samples_in(plan, phase)
    if phase == 'retreat':
        # Only its straight part: the samples up to the transfer height.
        z_top = np.flatnonzero(tcp[:, 2] >= plan.transfer_tcp_z - 1e-6)
        sel &= np.arange(len(sel)) <= z_top[z_top > np.flatnonzero(sel)[0]][0]
    xy = tcp[sel, :2]
    assert np.abs(xy - xy[0]).max() < 1e-4
    np.testing.assert_allclose(poses[sel, :3, 2], np.tile([0, 0, -1], (sel.sum(), 1)),
                               atol=1e-6)


def test_transfer_clears_walls_and_stack(plan):
    tcp, _ = tcp_positions(plan)
    sel = samples_in(plan, 'transfer')
    box_bottom = tcp[sel, 2] - 0.2
    assert box_bottom.min() >= -0.05 + CONFIG.clearance - 1e-3


def test_high_obstacle_raises_the_transfer():
    low = plan_pick_and_place(PICK, PLACE, 0.0, box_height=0.2, obstacle_top_z=-0.05,
                              q_start=LAYOUT.ready_q(), config=CONFIG)
    high = plan_pick_and_place(PICK, PLACE, 0.0, box_height=0.2, obstacle_top_z=0.2,
                               q_start=LAYOUT.ready_q(), config=CONFIG)
    assert high.transfer_tcp_z >= 0.2 + CONFIG.clearance + 0.2 - 1e-9
    assert high.transfer_tcp_z > low.transfer_tcp_z


def test_unreachable_place_fails_before_motion():
    with pytest.raises(PlanningError, match='no IK solution.*place'):
        plan_pick_and_place(PICK, [2.5, 0.0, 0.0], 0.0, config=CONFIG)
    with pytest.raises(PlanningError, match='no IK solution within the joint limits for the pla'):
        plan_pick_and_place(PICK, [-0.6, 1.05, -0.8], 0.0, config=CONFIG)
    with pytest.raises(PlanningError, match='no IK solution.*pick'):
        plan_pick_and_place([0.0, 0.0, 1.8], PLACE, 0.0, config=CONFIG)


@pytest.mark.parametrize('kwargs, match', [
    ({'pick_tcp': [0, 0]}, 'pick_tcp'),
    ({'place_tcp': [0, math.nan, 0]}, 'place_tcp'),
    ({'yaw': math.inf}, 'yaw'),
    ({'box_height': -0.1}, 'box_height'),
    ({'q_start': np.zeros(5)}, 'q_start'),
    ({'q_start': np.array([0, 0, 4.0, 0, 0, 0])}, 'q_start is outside'),
    ({'grasp_offset': (0.1, math.nan)}, 'grasp_offset'),
    ({'grasp_offset': (0.1,)}, 'grasp_offset'),
])
def test_bad_input_is_named(kwargs, match):
    args = {'pick_tcp': PICK, 'place_tcp': PLACE, 'yaw': 0.0}
    args.update(kwargs)
    with pytest.raises(PlanningError, match=match):
        plan_pick_and_place(args.pop('pick_tcp'), args.pop('place_tcp'), args.pop('yaw'),
                            config=CONFIG, **args)


def test_ur10e_and_home_start():
    cfg = PickPlaceConfig(robot='ur10e', tcp_offset=0.05)
    plan = plan_pick_and_place(PICK, PLACE, 1.0, box_height=0.1, q_start=HOME, config=cfg)
    tcp, _ = tcp_positions(plan, cfg)
    assert np.linalg.norm(tcp - PLACE, axis=1).min() < 1e-4
    assert check_limits(plan.trajectory, cfg.limits()).ok


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 1.15), st.floats(0.15, 0.75), st.floats(0.1, 0.4),
       st.sampled_from([0.0, math.pi / 2]))
def test_plans_across_the_container_respect_limits(x, y, h, yaw):
    # Away from the far wall's floor corners (out of reach: bench.ik_coverage counts them).
    centre = np.array([x, y, h / 2])
    plan = plan_pick_and_place(LAYOUT.pick_tcp(h), LAYOUT.place_tcp(centre, h), yaw,
                               box_height=h, obstacle_top_z=LAYOUT.obstacle_top_z(),
                               q_start=LAYOUT.ready_q(), config=CONFIG)
    report = check_limits(plan.trajectory, LIMITS)
    assert report.ok, report.violations


def test_limit_checker_catches_breaches(plan):
    from dataclasses import replace
    tr = plan.trajectory
    fast = replace(tr, velocities=tr.velocities * 3.0)
    assert any('velocity' in v for v in check_limits(fast, LIMITS).violations)
    jerky = replace(tr, accelerations=tr.accelerations * 3.0)
    assert any('acceleration' in v for v in check_limits(jerky, LIMITS).violations)
    t = tr.t.copy()
    t[5] = t[4]
    assert any('strictly increasing' in v
               for v in check_limits(replace(tr, t=t), LIMITS).violations)
    moving = replace(tr, velocities=tr.velocities.copy())
    moving.velocities[-1, 0] = 0.1
    assert any('zero velocity' in v for v in check_limits(moving, LIMITS).violations)
    far = replace(tr, positions=tr.positions.copy())
    far.positions[3, 2] = 3.5
    assert any('elbow_joint leaves' in v for v in check_limits(far, LIMITS).violations)


def test_ruckig_joint_motion_is_time_optimal_bound():
    limits = MotionLimits.for_robot('ur10')
    q0, q1 = np.zeros(6), np.array([1.5, -0.5, 2.0, 0.3, 0.0, -1.0])
    seg = time_joint_motion(q0, q1, limits, dt=0.01)
    np.testing.assert_allclose(seg.positions[-1], q1)
    np.testing.assert_allclose(seg.velocities[[0, -1]], 0.0, atol=1e-12)
    # No faster than the slowest joint at full speed, and jerk-limited, not instantaneous.
    bound = np.max(np.abs(q1 - q0) / limits.velocity)
    assert seg.duration > bound
    assert check_limits(seg, limits).ok
    slow = time_joint_motion(q0, q1, limits.scaled(0.5), dt=0.01)
    assert slow.duration > 1.9 * seg.duration


def test_time_path_reaches_length():
    t, s, sd, sdd = time_path(0.3, 1.0, 4.0, 40.0, dt=0.01)
    assert s[-1] == 0.3 and sd[-1] == 0.0 and sd.max() <= 1.0 + 1e-9
    assert np.all(np.diff(t) > 0)


def test_obstacle_top_from_heightmap():
    hm = np.zeros((4, 4))
    assert obstacle_top_from_heightmap(hm, -0.85, 0.8) == pytest.approx(-0.05)
    hm[1, 2] = 0.95
    assert obstacle_top_from_heightmap(hm, -0.85, 0.8) == pytest.approx(0.10)


def test_a_retreat_after_an_early_touch_down_rises_straight_and_ends_home():
    from bpp_arm.kinematics import forward
    from bpp_arm.layout import CellLayout
    from bpp_arm.planning import plan_pick_and_place, plan_retreat

    layout = CellLayout()
    cfg = PickPlaceConfig(tcp_offset=layout.tcp_offset)
    home = layout.ready_q()
    plan = plan_pick_and_place([0.95, 0.0, 0.1], [-0.2, 0.6, -0.6], 0.0, box_height=0.2,
                               q_start=home, config=cfg)
    start, end = next((s, e) for name, s, e in plan.phases if name == 'descend')
    # Stopped halfway down, a little off the plan (the contact pushed the wrist).
    q_stop = plan.trajectory.positions_at(np.array([0.5 * (start + end)]))[0] + 0.02
    retreat = plan_retreat(q_stop, plan.transfer_tcp_z, home, cfg)
    traj = retreat.trajectory
    assert np.allclose(traj.positions[0], q_stop) and np.allclose(traj.positions[-1], home)
    assert [name for name, _, _ in retreat.phases] == ['release', 'retreat']
    assert retreat.suction_on_time == retreat.suction_off_time == math.inf
    # Up the straight line: the TCP's x, y stay put until the transfer height.
    line_end = next(e for name, s, e in retreat.phases if name == 'release')
    ts = traj.t[(traj.t >= line_end)]
    tcp = forward(traj.positions_at(ts))[:, :3, 3]
    top = int(np.argmax(tcp[:, 2] >= plan.transfer_tcp_z - cfg.tcp_offset - 1e-3))
    assert top > 0 and np.abs(tcp[:top, :2] - tcp[0, :2]).max() < 2e-3
    assert np.all(np.diff(tcp[:top, 2]) >= -1e-6)


# -- two containers: a plan into container 1, the transfer over what it passes ----------------

LAYOUT_2 = CellLayout.for_cell(2)


def _transfer_tcp(plan):
    tcp, _ = tcp_positions(plan)
    return tcp[samples_in(plan, 'transfer')]


@pytest.mark.parametrize('centre', [(0.6, 0.4, 0.1), (0.15, 0.15, 0.55), (1.05, 0.65, 0.3)])
def test_a_plan_into_container_1_ends_over_its_target(centre):
    from bpp_arm.bench import plan_into

    h = 0.2
    plan = plan_into(LAYOUT_2, CONFIG, np.array(centre), h, math.pi / 2, container=1,
                     size=np.array([0.3, 0.2, h]))
    tcp, poses = tcp_positions(plan)
    at_place = np.argmin(np.abs(plan.trajectory.t - plan.suction_off_time))
    target = LAYOUT_2.place_tcp(np.array(centre), h, 1)
    np.testing.assert_allclose(tcp[at_place], target, atol=1e-4)
    # Over container 1 (base -y side), inside its walls, tool down.
    assert LAYOUT_2.container_at(tcp[at_place]) == 1
    np.testing.assert_allclose(poses[at_place, :3, 2], [0, 0, -1], atol=1e-6)
    # The parcel's bottom clears container 1's walls through the whole transfer.
    assert (_transfer_tcp(plan)[:, 2] - h).min() >= LAYOUT_2.wall_top_z(1) + CONFIG.clearance \
        - 1e-3
    assert check_limits(plan.trajectory, LIMITS).ok


def test_the_transfer_clears_an_obstacle_it_passes_over_and_no_other():
    from bpp_arm.planning import Obstacle

    h, centre = 0.2, np.array([0.6, 0.4, 0.1])
    args = (LAYOUT_2.pick_tcp(h), LAYOUT_2.place_tcp(centre, h, 1), 0.0)
    kw = dict(box_height=h, obstacle_top_z=LAYOUT_2.wall_top_z(1), q_start=LAYOUT.ready_q(),
              config=CONFIG, parcel_radius=0.18)
    low = plan_pick_and_place(*args, **kw)
    # A tall footprint where the low transfer goes by, halfway; another one off its path.
    mid = _transfer_tcp(low)[len(_transfer_tcp(low)) // 2]
    on_path = Obstacle((mid[0] - 0.05, mid[1] - 0.05), (mid[0] + 0.05, mid[1] + 0.05),
                       low.transfer_tcp_z, 'tall')
    off_path = Obstacle((-0.6, 0.3), (0.6, 1.0), 0.4, 'off')
    high = plan_pick_and_place(*args, obstacles=[on_path, off_path], **kw)
    tcp = _transfer_tcp(high)
    over = ((np.abs(tcp[:, 0] - mid[0]) <= 0.05 + 0.18)
            & (np.abs(tcp[:, 1] - mid[1]) <= 0.05 + 0.18))
    assert over.any()
    assert (tcp[over, 2] - h).min() >= on_path.top_z + CONFIG.clearance - 1e-3
    assert high.transfer_tcp_z > low.transfer_tcp_z
    # Only the footprint it does not pass over: the same plan as without.
    same = plan_pick_and_place(*args, obstacles=[off_path], **kw)
    assert same.transfer_tcp_z == low.transfer_tcp_z
    np.testing.assert_array_equal(same.trajectory.positions, low.trajectory.positions)


def test_container_0_is_not_in_the_way_into_container_1():
    # The cell's own obstacles change nothing for the transfer into container 1: it turns away
    # from container 0 (whose walls are no higher than container 1's anyway).
    h, centre = 0.2, np.array([0.6, 0.4, 0.1])
    top, obstacles = LAYOUT_2.transfer_obstacles(1)
    args = (LAYOUT_2.pick_tcp(h), LAYOUT_2.place_tcp(centre, h, 1), 0.0)
    kw = dict(box_height=h, obstacle_top_z=top, q_start=LAYOUT.ready_q(), config=CONFIG)
    with_cell = plan_pick_and_place(*args, obstacles=obstacles, parcel_radius=0.2, **kw)
    alone = plan_pick_and_place(*args, **kw)
    assert with_cell.transfer_tcp_z == alone.transfer_tcp_z


def test_bad_obstacles_are_named():
    from bpp_arm.planning import Obstacle

    with pytest.raises(PlanningError, match='parcel_radius'):
        plan_pick_and_place(PICK, PLACE, 0.0, parcel_radius=-0.1, config=CONFIG)
    with pytest.raises(PlanningError, match="obstacle 'x'"):
        plan_pick_and_place(PICK, PLACE, 0.0, config=CONFIG,
                            obstacles=[Obstacle((0.0, 0.0), (1.0, math.nan), 0.0, 'x')])
