"""The wrist-flipped IK branch: where the ready pose's branch sweeps its forearm through the
arm-side wall, the same shoulder and elbow with wrist 2 the other way round comes down clear.
The reachability map counts both, and the planner plans on the one that reaches."""

import math

import numpy as np
import pytest

from bpp_arm.collision import PlanningScene
from bpp_arm.layout import CellLayout, READY_BRANCH
from bpp_arm.planning import (_branch_of, _tool0_pose, parcel_modes, PickPlaceConfig,
                              plan_pick_and_place, WRIST_BIT)
from bpp_arm.reachability import MAP_BRANCHES, PlaceChecker

LAYOUT = CellLayout.for_cell(1)
CFG = PickPlaceConfig(tcp_offset=LAYOUT.tcp_offset)
FLIPPED = READY_BRANCH ^ WRIST_BIT


@pytest.fixture(scope='module')
def checker():
    c = PlaceChecker(LAYOUT)
    yield c
    c.close()


def _branch_at(q, robot='ur10'):
    from bpp_arm.kinematics import forward
    return _branch_of(forward(q[None], robot)[0], q, robot)


def test_the_map_counts_the_ready_branch_and_its_wrist_flip(checker):
    assert MAP_BRANCHES == (READY_BRANCH, FLIPPED)
    m = checker.map
    assert m.branch_top is not None and m.branches == MAP_BRANCHES
    assert np.array_equal(m.min_top, m.branch_top.min(axis=-1))
    # The middle of the arm-side strip (0.1 m off the arm-side wall, y = 0.7): the ready
    # branch only from high up, the flipped one from the floor.
    i = int(np.argmin(np.abs(m.xs - 0.6)))
    j = int(np.argmin(np.abs(m.ys - 0.7)))
    ready, flipped = m.branch_top[0, i, j, 0]
    assert ready >= 0.6 and flipped <= 0.1
    assert m.place_branch(0, 0.6, 0.7, 0.2, 0) == FLIPPED
    # The far side: the ready branch (first in the map's order).
    assert m.place_branch(0, 0.6, 0.2, 0.2, 0) == READY_BRANCH


@pytest.mark.parametrize('yaw_index', [0, 1])
def test_a_low_place_by_the_arm_side_wall_descends_on_the_flipped_branch(checker, yaw_index):
    size = (0.2, 0.2, 0.2)
    plan = checker.plan(0, np.array([0.6, 0.7, 0.1]), size, yaw_index, None)
    assert _branch_at(plan.waypoints['place']) == FLIPPED
    assert _branch_at(plan.waypoints['pick']) == READY_BRANCH
    # The first plan tried is on the flipped branch (the map's hint), and it clears.
    assert plan.alternatives_tried <= 1
    assert checker.scene.check(plan.trajectory.positions, size, parcel_modes(plan),
                               every=True) is None


def test_a_cycle_on_the_flipped_branch_changes_branch_only_without_the_parcel():
    # The whole cycle on the flipped branch: pick, lift, transfer and descend on it; the
    # joint moves between branches are the approach and the retreat.
    size = (0.2, 0.2, 0.3)
    with PlanningScene(LAYOUT) as scene:
        place = LAYOUT.place_tcp(np.array([1.0, 0.7, 0.15]), 0.31)
        plan = plan_pick_and_place(
            LAYOUT.pick_tcp(size[2]), place, LAYOUT.place_yaw(0.0), box_height=size[2],
            obstacle_top_z=LAYOUT.wall_top_z(), q_start=LAYOUT.ready_q(), config=CFG,
            scene=scene, box_size=size, cycle_branches=(FLIPPED,), place_branch=None)
        assert 'cycle on IK branch' in plan.variant
        t = plan.trajectory.t
        held = parcel_modes(plan) > 0
        for q in plan.trajectory.positions[held]:
            assert _branch_at(q) == FLIPPED
        assert _branch_at(plan.trajectory.positions[0]) == READY_BRANCH
        assert _branch_at(plan.trajectory.positions[-1]) == READY_BRANCH
        assert t[-1] == pytest.approx(plan.duration)


def test_a_line_keeps_a_joint_in_range_a_whole_turn_away():
    # A descend whose wrist 1, continued from the reference's whole turn, would leave its
    # +-2 pi range: the line takes the turn that stays in range.
    from bpp_arm.planning import _line
    top = LAYOUT.place_tcp(np.array([0.6, 0.7, 0.7]), 0.0)
    low = LAYOUT.place_tcp(np.array([0.6, 0.7, 0.2]), 0.0)
    yaw = LAYOUT.place_yaw(0.0) + math.pi
    from bpp_arm.kinematics import inverse_batch
    sols, valid = inverse_batch(_tool0_pose(top, yaw, CFG.tcp_offset)[None], 'ur10',
                                branch=FLIPPED)
    assert valid[0, 0]
    ref = sols[0, 0].copy()
    ref[3] -= 2 * math.pi   # the reference a whole turn down
    line = _line('descend', top, low, yaw, ref, CFG, CFG.limits(), exact_start=False,
                 branch=FLIPPED)
    lim = CFG.limits()
    assert np.all(line.positions >= lim.position_lower)
    assert np.all(line.positions <= lim.position_upper)
