"""Robot-packable placements (bpp_sim.robot_packable with bpp_arm.reachability): the TCP of
candidates, the reachability mask of the two-container cell, the refine loop."""

import numpy as np
import pytest

from bpp_sim.packing.candidates import Candidates
from bpp_sim.robot_packable import (candidate_tcp, grasp_room, MAX_GRASP_OFFSET, reach_mask,
                                    reachable_extremes, select)

reachability = pytest.importorskip('bpp_arm.reachability')
layout_mod = pytest.importorskip('bpp_arm.layout')
planning = pytest.importorskip('bpp_arm.planning')


@pytest.fixture(scope='module')
def checker():
    c = reachability.PlaceChecker(layout_mod.CellLayout.for_cell(2))
    yield c
    c.close()


def _cands(rows):
    """Candidates from (container, x, y, z, orientation, dx, dy, dz) rows (cells)."""
    n = len(rows)
    c = Candidates.empty(n)
    for i, (k, x, y, z, o, dx, dy, dz) in enumerate(rows):
        c.container[i], c.x[i], c.y[i], c.z[i], c.orientation[i] = k, x, y, z, o
        c.size[i] = (dx, dy, dz)
    c.count = n
    return c


def test_candidate_tcp_is_the_top_face_centre():
    c = _cands([(0, 10, 20, 30, 1, 16, 17, 32)])
    x, y, top, yaw = candidate_tcp(c, 0.01, 0.32, 0.01, 'yaw')
    assert (x[0], y[0], top[0], yaw[0]) == pytest.approx((0.18, 0.285, 0.63, 1))


def test_the_near_arm_side_corner_under_a_tall_stack_is_masked(checker):
    # A tall parcel (top 0.4 m) in a corner by the arm of each container (y = 0.8 m: every
    # frame's y points toward the arm), and the same parcel in the middle.
    box = (17, 16, 32)
    rows = [(0, 0, 80 - box[1], 8, 1, *box), (1, 0, 80 - box[1], 8, 1, *box),
            (0, 52, 32, 8, 1, *box), (1, 52, 32, 8, 1, *box)]
    mask = reach_mask(checker, _cands(rows), np.ones(4, dtype=bool), 0.01, 0.32, 0.01, 'yaw')
    assert mask.tolist() == [False, False, True, True]
    # High enough, the corner is reached: the forearm passes over the wall.
    high = [(0, 0, 80 - box[1], 44, 1, *box)]   # top 0.77 m
    assert reach_mask(checker, _cands(high), np.ones(1, dtype=bool), 0.01, 0.32, 0.01,
                      'yaw').tolist() == [True]


def test_a_narrow_parcel_by_a_wall_is_held_off_its_centre_away_from_the_wall(checker):
    # A 0.34 x 0.10 m parcel (0.12 m of cells with the 2 cm margin) flush against the far wall
    # (y = 0): its centre, 6 cm from the wall, is where the wrist meets the wall. Held 2 cm off
    # its centre toward the room (the cup, 3 cm in radius, still all on the 5 cm half-width),
    # the wrist clears it.
    rows = [(0, 40, 0, 0, 0, 36, 12, 29)]
    centred = reach_mask(checker, _cands(rows), np.ones(1, dtype=bool), 0.01, 0.29, 0.01,
                         'yaw')
    assert centred.tolist() == [False]
    cands = _cands(rows)
    held = reach_mask(checker, cands, np.ones(1, dtype=bool), 0.01, 0.29, 0.01, 'yaw',
                      box_lw=(0.34, 0.10))
    assert held.tolist() == [True]
    gx, gy = cands.at(0)['grasp']
    assert gx == 0.0 and gy == pytest.approx(0.05 - checker.scene.config.tool_radius)
    # Turned a quarter (yaw index 1), the same parcel's room is along the container's x.
    assert grasp_room((0.34, 0.10), np.array([1]), 0.03)[0] == pytest.approx([0.02])
    # At most MAX_GRASP_OFFSET off the centre, however large the face.
    assert grasp_room((0.9, 0.10), np.array([0]), 0.03)[0] == pytest.approx(
        [MAX_GRASP_OFFSET])


def test_a_parcel_by_a_wall_is_looked_up_on_the_wall_band(checker):
    # A 0.34 x 0.12 m parcel flush against the far wall (y = 0) of an empty container: its TCP
    # 7 cm from the wall is between the 5 cm grid's first two nodes, where the band's 1 cm
    # nodes say the wrist clears the wall (on the 5 cm grid alone it was masked).
    rows = [(0, 40, 0, 0, 0, 36, 14, 29)]
    assert reach_mask(checker, _cands(rows), np.ones(1, dtype=bool), 0.01, 0.29, 0.01,
                      'yaw').tolist() == [True]
    assert 0.07 in np.round(checker.map.ys, 9) and 0.06 in np.round(checker.map.ys, 9)


def test_the_tool_column_masks_a_place_under_a_taller_neighbour(checker):
    # A 0.1 m box in the middle of container 0 beside a 0.5 m tall neighbour: the suction
    # tool's descend would meet the neighbour (grown as the planning scene grows it); with a
    # neighbour no taller than the box, or further away, it clears.
    box = (12, 12, 10)
    rows = [(0, 50, 30, 0, 0, *box)]
    heights = np.zeros((120, 80))
    heights[62:90, 30:60] = 0.5
    mask = reach_mask(checker, _cands(rows), np.ones(1, dtype=bool), 0.01, 0.1, 0.01, 'yaw',
                      [heights, None])
    assert mask.tolist() == [False]
    low = np.where(heights > 0, 0.05, 0.0)
    assert reach_mask(checker, _cands(rows), np.ones(1, dtype=bool), 0.01, 0.1, 0.01, 'yaw',
                      [low, None]).tolist() == [True]
    far = np.zeros((120, 80))
    far[80:110, 30:60] = 0.5
    assert reach_mask(checker, _cands(rows), np.ones(1, dtype=bool), 0.01, 0.1, 0.01, 'yaw',
                      [far, None]).tolist() == [True]
    # The swept check agrees where the column refuses.
    with pytest.raises(planning.PlanningError):
        checker.plan(0, np.array([0.56, 0.36, 0.05]), (0.1, 0.1, 0.1), 0, [heights, None])


def test_disc_max_is_the_highest_within_the_radius():
    g = np.zeros((9, 9))
    g[4, 4] = 1.0
    d = reachability.disc_max(g, 2)
    assert d[4, 2] == d[2, 4] == d[3, 3] == 1.0     # within 2 cells
    assert d[2, 2] == 0.0 and d[4, 1] == 0.0        # diagonal 2.8, straight 3: outside


def test_the_swept_check_refuses_what_the_map_lets_through(checker):
    # Over a tall stack on the arm's side of container 1, the far side's floor: the forearm
    # meets the stack (the map knows only the walls).
    heights = np.zeros((120, 80))
    heights[:, 35:] = 0.6
    with pytest.raises(planning.PlanningError):
        checker.plan(1, np.array([0.6, 0.15, 0.05]), (0.2, 0.2, 0.1), 0, [None, heights])
    plan = checker.plan(1, np.array([0.6, 0.15, 0.05]), (0.2, 0.2, 0.1), 0, [None, None])
    assert plan.duration > 0


class _Ranked:
    """A policy that takes the first unmasked candidate."""

    def select(self, obs, info):
        i = int(np.flatnonzero(info['action_mask'])[0])
        return i, float(-i)


def test_select_asks_again_when_the_choice_cannot_be_planned():
    mask = np.ones(4, dtype=bool)
    info = {'action_mask': mask}
    action, _, failed = select(_Ranked(), {}, info, lambda i: None if i == 2 else f'no {i}')
    assert action == 2 and failed == ['no 0', 'no 1']
    action, _, failed = select(_Ranked(), {}, {'action_mask': np.ones(4, dtype=bool)},
                               lambda i: 'never', tries=3)
    assert action is None and len(failed) == 3


def test_quick_refusals_do_not_count_toward_the_tries():
    # Candidates 0-3 fail the quick look, 4 passes it but not the full plan, 5 is planned.
    quick = (lambda i: f'blocked {i}' if i < 4 else None)
    action, _, failed = select(_Ranked(), {}, {'action_mask': np.ones(8, dtype=bool)},
                               lambda i: None if i == 5 else f'no {i}', tries=2, quick=quick)
    assert action == 5
    assert failed == ['blocked 0', 'blocked 1', 'blocked 2', 'blocked 3', 'no 4']
    # At most quick_tries quick refusals; the choices after them go to the full plan alone.
    action, _, failed = select(_Ranked(), {}, {'action_mask': np.ones(8, dtype=bool)},
                               lambda i: None if i == 2 else f'no {i}', tries=5,
                               quick=lambda i: 'blocked', quick_tries=2)
    assert action == 2 and failed == ['blocked', 'blocked']


def test_the_quick_look_refuses_a_descend_over_a_tall_stack(checker):
    # The far side's floor beyond a tall stack on the arm's side (as the swept check test
    # above): the forearm meets the stack on both of the map's branches.
    heights = np.zeros((120, 80))
    heights[:, 35:] = 0.6
    why = checker.descend_check(1, np.array([0.6, 0.15, 0.05]), (0.2, 0.2, 0.1), 0,
                                [None, heights])
    assert why is not None and 'stack' in why
    assert checker.descend_check(1, np.array([0.6, 0.15, 0.05]), (0.2, 0.2, 0.1), 0,
                                 [None, None]) is None


def _reach_where(ok):
    """A reach function: the arm reaches a candidate where ok(x, y) (cells)."""
    return lambda cands, mask: mask & ok(cands.x, cands.y)


def test_reachable_extremes_are_the_corners_of_the_region_the_arm_reaches():
    hm = np.zeros((1, 20, 10), dtype=np.int32)
    setting = dict(orientations='none', rule='com', generator='extreme', support_ratio=0.8)
    # The origin corner is out of reach, x >= 5 and y >= 3 is not: the region's corner.
    reach = _reach_where(lambda x, y: (x >= 5) & (y >= 3))
    cands, mask = reachable_extremes(hm, (4, 3, 2), 10, reach, **setting)
    assert [(cands.at(i)['x'], cands.at(i)['y']) for i in np.flatnonzero(mask)] == [(5, 3)]
    # A stack in the corner: the box beside it on the floor and on top of it are both corners
    # of what the arm reaches (x >= 2), the lowest first.
    hm[0, :6, :5] = 4
    cands, mask = reachable_extremes(hm, (4, 3, 2), 10, _reach_where(lambda x, y: x >= 2),
                                     **setting)
    got = [(cands.at(i)['x'], cands.at(i)['y'], cands.at(i)['z']) for i in range(cands.count)]
    assert mask.all() and (2, 0, 4) in got and (6, 0, 0) in got and (2, 5, 0) in got
    assert all(x >= 2 for x, _, _ in got)
    # Nothing reached: nothing offered.
    cands, mask = reachable_extremes(hm, (4, 3, 2), 10, _reach_where(lambda x, y: x < 0),
                                     **setting)
    assert cands.count == 0 and not mask.any()


def test_reachable_extremes_in_the_cell_offer_what_the_map_reaches(checker):
    # A 0.12 x 0.23 x 0.26 m parcel into the cell's empty container: the one extreme point is
    # the origin corner, which the arm does not reach low; the region's corners it does.
    from bpp_sim.packing.candidates import heightmap_candidates
    hm = np.zeros((2, 120, 80), dtype=np.int32)
    box = (14, 25, 26)     # cells, with a 2 cm margin
    setting = dict(orientations='yaw', rule='com', generator='extreme', support_ratio=0.8)
    cands, mask = heightmap_candidates(hm[:1], box, 80, **setting)

    def reach(cs, m):
        return reach_mask(checker, cs, m, 0.01, 0.26, 0.01, 'yaw', [hm[0] * 0.01])
    assert mask.any() and not reach(cands, mask).any()
    ext, ext_mask = reachable_extremes(hm[:1], box, 80, reach, **setting)
    assert ext_mask.sum() >= 1
    assert reach(ext, ext_mask).all()
    assert (ext.z[:ext.count] == 0).all()      # on the floor, the lowest first


def test_packable_candidates_fall_back_to_the_region_only_when_the_arm_reaches_none():
    from bpp_sim.packing.candidates import heightmap_candidates
    from bpp_sim.robot_packable import packable_candidates
    hm = np.zeros((1, 20, 10), dtype=np.int32)
    setting = dict(orientations='none', rule='com', support_ratio=0.8)
    cands, mask = heightmap_candidates(hm, (4, 3, 2), 10, generator='extreme', **setting)
    everywhere = _reach_where(lambda x, y: x >= 0)
    got, got_mask, fell_back = packable_candidates(cands, mask, everywhere, hm, (4, 3, 2), 10,
                                                   **setting)
    assert got is cands and not fell_back and got_mask.any()
    away = _reach_where(lambda x, y: x >= 5)       # the origin corner is out of reach
    got, got_mask, fell_back = packable_candidates(cands, mask, away, hm, (4, 3, 2), 10,
                                                   **setting)
    assert fell_back and [(got.at(i)['x'], got.at(i)['y']) for i in
                          np.flatnonzero(got_mask)] == [(5, 0)]
    got, got_mask, fell_back = packable_candidates(cands, mask, away, hm, (4, 3, 2), 10,
                                                   extremes=False, **setting)
    assert got is cands and not fell_back and not got_mask.any()


def test_the_structured_env_offers_only_what_the_arm_reaches():
    from bpp_sim.packing.env import PackingConfig, StructuredPacking
    from bpp_sim.packing.sequence import Box, Sequence
    # Every grid position of a small box, then a tall stack by the arm: the packable mask is
    # the plain one AND the reach, judged on the env's own heightmap.
    seq = Sequence((1.2, 0.8, 0.8), [Box('a', (0.3, 0.3, 0.6)), Box('s', (0.15, 0.15, 0.1))],
                   unit='m')
    masks = {}
    for packable in (False, True):
        env = StructuredPacking(PackingConfig(stability='com', candidates='grid',
                                              robot_packable=packable).for_sequence(seq))
        try:
            _, info = env.reset(seed=0, options={'sequence': seq})
            assert (env.checker is not None) == packable
            first = info['action_mask'].copy()
            cands = info['candidates']
            # The tall box in the far corner (x, y = 0): reachable on an empty floor.
            action = int(np.flatnonzero(first & (cands.x == 0) & (cands.y == 0)
                                        & (cands.orientation == 0))[0])
            _, _, _, _, info = env.step(action)
            masks[packable] = info['action_mask'].copy()
            if packable:
                heights = [env.heightmaps[0].astype(float) * 0.01]
                expected = reach_mask(env.checker, info['candidates'], masks[False], 0.01, 0.1,
                                      0.01, 'yaw', heights, box_lw=(0.15, 0.15))
                assert env.check_action(int(np.flatnonzero(masks[True])[0])) is None
        finally:
            env.close()
    assert masks[True].sum() < masks[False].sum()
    assert not (masks[True] & ~masks[False]).any()
    assert np.array_equal(masks[True], expected)


def test_the_structured_env_refuses_robot_packable_for_a_sequence_in_cells():
    from bpp_sim.packing.env import PackingConfig, StructuredPacking
    from bpp_sim.packing.sequence import Box, Sequence
    seq = Sequence((10, 10, 10), [Box('a', (2, 2, 2))], unit='cells')
    env = StructuredPacking(PackingConfig(robot_packable=True).for_sequence(seq))
    with pytest.raises(ValueError, match='robot_packable needs a metric sequence'):
        env.reset(seed=0, options={'sequence': seq})
    env.close()
