"""Stability rules: hand-built cases with known answers, and stack never looser than com."""

import numpy as np
from hypothesis import given, settings, strategies as st

from bpp_sim.packing.candidates import heightmap_candidates
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.sequence import Box, Sequence
from bpp_sim.packing.stability import (StackStructure, convex_hull, heightmap_stable,
                                       _inside_shrunk_box, strictly_inside,
                                       support_polygon)


def _index(info, x, y, orientation=0):
    c = info['candidates']
    real = np.arange(len(c)) < c.count
    hit = np.flatnonzero((c.x == x) & (c.y == y) & (c.orientation == orientation) & real)
    assert len(hit) == 1, (x, y)
    return int(hit[0])


def _build(rule, boxes, positions):
    """Place boxes[:-1] at positions, return (env, info) with the last box current."""
    seq = Sequence((10, 10, 10), [Box(f'b{i}', s) for i, s in enumerate(boxes)])
    env = StructuredPacking(PackingConfig(stability=rule, candidates='grid',
                                          orientations='none'))
    obs, info = env.reset(options={'sequence': seq})
    for x, y in positions:
        a = _index(info, x, y)
        assert info['action_mask'][a]
        obs, _, done, _, info = env.step(a)
        assert not done
    return env, info


# D on the floor, C overhanging it (centre just inside D's shrunk hull), E on C's far end.
TIPPING = ([(4, 4, 2), (7, 4, 1), (2, 4, 4)], [(0, 0), (0, 0)], (5, 0))


def test_load_passed_down_tips_the_overhang():
    boxes, placed, (x, y) = TIPPING
    env, info = _build('com', boxes, placed)
    assert info['action_mask'][_index(info, x, y)]  # the box alone sits well on C
    env, info = _build('stack', boxes, placed)
    assert not info['action_mask'][_index(info, x, y)]  # C + E tip over D's edge


def test_centre_on_the_shrunk_edge_counts_as_outside():
    square = support_polygon(np.array([[0, 0], [4, 0], [0, 4], [4, 4]]))
    assert strictly_inside((3.5, 2.0), square)
    assert not strictly_inside((3.8, 2.0), square)  # exactly on the 10%-shrunk edge
    assert not strictly_inside((3.9, 2.0), square)


def test_support_margin_keeps_the_centre_away_from_the_support_edge():
    square = support_polygon(np.array([[0, 0], [4, 0], [0, 4], [4, 4]]))
    assert strictly_inside((3.5, 2.0), square, margin=0.2)   # 0.3 from the shrunk edge
    assert not strictly_inside((3.5, 2.0), square, margin=0.35)
    hm = np.zeros((6, 6), dtype=np.int32)
    hm[:3, :] = 2
    xs, ys, zs = np.array([0, 1, 2]), np.array([0, 0, 0]), np.array([2, 2, 2])
    # At x = 0 the centre (2) is 0.85 inside the shrunk contact [0.15, 2.85].
    assert heightmap_stable('com', hm, xs, ys, zs, 4, 4, margin=0.8).tolist() == \
        [True, False, False]
    assert not heightmap_stable('com', hm, xs, ys, zs, 4, 4, margin=0.9).any()
    # The vectorised test of a filled contact box agrees with the polygon test.
    rng = np.random.default_rng(0)
    x1, y1 = rng.integers(0, 5, 200), rng.integers(0, 5, 200)
    x2, y2 = x1 + rng.integers(1, 6, 200), y1 + rng.integers(1, 6, 200)
    px, py = rng.uniform(0, 10, 200), rng.uniform(0, 10, 200)
    for margin in (0.0, 0.3, 1.0):
        got = _inside_shrunk_box(px, py, x1, y1, x2, y2, margin)
        want = [strictly_inside((px[i], py[i]), support_polygon(
            np.array([[x1[i], y1[i]], [x2[i], y1[i]], [x1[i], y2[i]], [x2[i], y2[i]]])), margin)
            for i in range(200)]
        assert got.tolist() == want
    # The stack rule keeps it for every box a load reaches.
    for margin, ok in ((0.8, True), (0.9, False)):
        s = StackStructure((10, 10), margin=margin)
        s.add(0, 0, 0, 4, 4, 2, 16)
        assert s.check(1, 0, 2, 4, 4, 2, 16) == ok   # centre x 3, contact x [1, 4]


def test_hull_drops_collinear_points():
    hull = convex_hull(np.array([[0, 0], [1, 0], [2, 0], [2, 2], [0, 2], [1, 1]]))
    assert len(hull) == 4


def test_heightmap_rules_on_a_step():
    hm = np.zeros((6, 6), dtype=np.int32)
    hm[:3, :] = 2  # a ledge of height 2 over x < 3
    xs, ys, zs = np.array([0, 1, 2]), np.array([0, 0, 0]), np.array([2, 2, 2])
    # 4x4 footprint at x = 0, 1, 2: 3, 2, 1 rows of 4 on the ledge.
    assert heightmap_stable('flat', hm, xs, ys, zs, 4, 4).tolist() == [False] * 3
    assert heightmap_stable('support-ratio', hm, xs, ys, zs, 4, 4, 0.5).tolist() == \
        [True, True, False]
    # com: the centre x+2 against the contact hull [x, 3] shrunk 10%.
    assert heightmap_stable('com', hm, xs, ys, zs, 4, 4).tolist() == [True, False, False]
    assert heightmap_stable('none', hm, xs, ys, zs, 4, 4).all()


def test_structure_lever_rule_two_supports():
    s = StackStructure((10, 10))
    s.add(0, 0, 0, 2, 4, 3, 24)
    s.add(6, 0, 0, 2, 4, 3, 24)
    # A bridge over both pillars, centre between them: load split by the lever rule.
    assert s.check(0, 0, 3, 8, 4, 1, 32)
    s.add(0, 0, 3, 8, 4, 1, 32)
    shares = [sum(m for _, m in s.loads[i].values()) for i in (0, 1)]
    np.testing.assert_allclose(shares, [16, 16])


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_stack_is_never_looser_than_com(seed):
    env = StructuredPacking(PackingConfig(stability='stack', candidates='grid',
                                          orientations='yaw'))
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    done = False
    while not done:
        com_c, com_mask = heightmap_candidates(obs['heightmaps'], obs['box'], 10, rule='com',
                                               generator='grid',
                                               max_candidates=env.n_actions)
        c = info['candidates']
        np.testing.assert_array_equal(com_c.x, c.x)
        np.testing.assert_array_equal(com_c.orientation, c.orientation)
        assert not (info['action_mask'] & ~com_mask).any()
        obs, _, done, _, info = env.step(int(rng.choice(np.flatnonzero(info['action_mask']))))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), dx=st.integers(1, 6), dy=st.integers(1, 5))
def test_com_matches_brute_force_hull_of_all_cell_corners(seed, dx, dy):
    from bpp_sim.packing.candidates import drop_heights
    hm = np.random.default_rng(seed).integers(0, 4, (10, 8)).astype(np.int32)
    z = drop_heights(hm, dx, dy)
    xs, ys = (a.ravel() for a in np.indices(z.shape))
    zs = z[xs, ys]
    got = heightmap_stable('com', hm, xs, ys, zs, dx, dy)
    for i in range(len(xs)):
        if zs[i] == 0:
            assert got[i]
            continue
        cells = np.argwhere(hm[xs[i]:xs[i] + dx, ys[i]:ys[i] + dy] == zs[i])
        pts = [(xs[i] + a + u, ys[i] + b + v) for a, b in cells for u in (0, 1) for v in (0, 1)]
        assert got[i] == strictly_inside((xs[i] + dx / 2, ys[i] + dy / 2), support_polygon(pts))


# --- cdrl: CDRL's rule (the box rests on the highest cell under it; f = share of footprint
# cells at that height, k = footprint corners at it; f > 0.95, or k = 3 and f > 0.85, or
# k = 4 and f > 0.5). Each case is a footprint pattern: 1 = a cell at the drop height 3,
# 0 = a cell at height 1 (below it).

def _cdrl(pattern) -> bool:
    top = np.asarray(pattern, dtype=np.int32)
    dx, dy = top.shape
    hm = np.zeros((dx + 2, dy + 2), dtype=np.int32)  # room around it: not part of the test
    hm[1:1 + dx, 1:1 + dy] = np.where(top == 1, 3, 1)
    return bool(heightmap_stable('cdrl', hm, np.array([1]), np.array([1]), np.array([3]),
                                 dx, dy)[0])


def _pattern(dx, dy, low=()):
    p = np.ones((dx, dy), dtype=int)
    for x, y in low:
        p[x, y] = 0
    return p


CORNERS_5x4 = [(0, 0), (4, 0), (0, 3), (4, 3)]


def test_cdrl_level_and_floor_are_accepted():
    assert _cdrl(_pattern(3, 2))  # f = 1
    hm = np.zeros((6, 6), dtype=np.int32)
    assert heightmap_stable('cdrl', hm, np.array([0]), np.array([0]), np.array([0]), 3, 3)[0]


def test_cdrl_four_corners_needs_more_than_half():
    # 4x4 = 16 cells, the four corners at the top: 8 cells (f = 0.5) is not enough, 9 is.
    half = _pattern(4, 4, [(1, 0), (2, 0), (1, 1), (2, 1), (1, 2), (2, 2), (1, 3), (2, 3)])
    assert half.sum() == 8 and not _cdrl(half)
    more = half.copy()
    more[1, 1] = 1
    assert _cdrl(more)  # f = 9/16


def test_cdrl_three_corners_needs_more_than_85_percent():
    # 5x4 = 20 cells, one corner below: 18/20 = 0.9 passes, 17/20 = 0.85 (exactly) does not.
    assert _cdrl(_pattern(5, 4, [(0, 0), (2, 1)]))
    assert not _cdrl(_pattern(5, 4, [(0, 0), (2, 1), (2, 2)]))
    # 0.8 with three corners: no.
    assert not _cdrl(_pattern(5, 4, [(4, 3), (1, 1), (2, 1), (3, 1)]))


def test_cdrl_two_corners_needs_more_than_95_percent():
    # Two corners below and f = 0.9 (5x4): neither corner branch applies.
    assert not _cdrl(_pattern(5, 4, CORNERS_5x4[:2]))
    # 8x5 = 40 cells with two corners below: f = 0.95 exactly, rejected; 7x7: 47/49 passes.
    assert not _cdrl(_pattern(8, 5, [(0, 0), (7, 4)]))
    assert _cdrl(_pattern(7, 7, [(0, 0), (6, 6)]))


def test_cdrl_no_corner_at_the_top_needs_more_than_95_percent():
    # 10x10 with its four corners below: f = 0.96 passes; one more cell below (0.95) fails.
    corners = [(0, 0), (9, 0), (0, 9), (9, 9)]
    assert _cdrl(_pattern(10, 10, corners))
    assert not _cdrl(_pattern(10, 10, corners + [(5, 5)]))
    # Only the interior at the top of a 4x4 (f = 0.25): no.
    assert not _cdrl(_pattern(4, 4, [(x, y) for x in range(4) for y in range(4)
                                     if x in (0, 3) or y in (0, 3)]))


def test_cdrl_one_cell_wide_footprint_counts_each_end_twice():
    # 1x5: the corner cells are the two ends, each counted as two corners.
    assert _cdrl(_pattern(1, 5, [(0, 2)]))        # k = 4, f = 0.8
    assert not _cdrl(_pattern(1, 5, [(0, 4)]))    # k = 2, f = 0.8
    assert not _cdrl(_pattern(1, 5, [(0, 0), (0, 2), (0, 3)]))  # k = 2


def test_cdrl_judges_the_highest_cells_only():
    # A footprint resting on one high cell over a flat plateau: the plateau does not count.
    hm = np.full((6, 6), 2, dtype=np.int32)
    hm[0, 0] = 3
    assert not heightmap_stable('cdrl', hm, np.array([0]), np.array([0]), np.array([3]),
                                4, 4)[0]
    assert heightmap_stable('cdrl', hm, np.array([1]), np.array([1]), np.array([2]), 4, 4)[0]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), dx=st.integers(1, 6), dy=st.integers(1, 6))
def test_cdrl_matches_a_cell_by_cell_count(seed, dx, dy):
    from bpp_sim.packing.candidates import drop_heights
    hm = np.random.default_rng(seed).integers(0, 3, (9, 8)).astype(np.int32)
    z = drop_heights(hm, dx, dy)
    xs, ys = (a.ravel() for a in np.indices(z.shape))
    zs = z[xs, ys]
    got = heightmap_stable('cdrl', hm, xs, ys, zs, dx, dy)
    for i in range(len(xs)):
        window = hm[xs[i]:xs[i] + dx, ys[i]:ys[i] + dy]
        top = int(window.max())
        f = sum(int(v == top) for v in window.ravel()) / (dx * dy)
        k = sum(int(window[a, b] == top) for a in (0, dx - 1) for b in (0, dy - 1))
        want = top == 0 or f > 0.95 or (k == 3 and f > 0.85) or (k == 4 and f > 0.5)
        assert got[i] == want, (xs[i], ys[i], f, k)


def test_pct_is_another_name_for_stack():
    from bpp_sim.packing.stability import RULE_NAMES, check_rule
    assert check_rule('pct') == 'stack' and check_rule('cdrl') == 'cdrl'
    assert 'pct' in RULE_NAMES
    assert PackingConfig(stability='pct').stability == 'stack'
    boxes, placed, (x, y) = TIPPING
    env, info = _build('pct', boxes, placed)
    assert not info['action_mask'][_index(info, x, y)]  # the same answer as stack
    try:
        check_rule('pcd')
    except ValueError as exc:
        assert 'pcd' in str(exc) and 'pct' in str(exc)
    else:
        raise AssertionError('an unknown rule must be an error')
