"""Stability rules: hand-built cases with known answers, and stack never looser than com."""

import numpy as np
from hypothesis import given, settings, strategies as st

from bpp_sim.packing.candidates import heightmap_candidates
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.sequence import Box, Sequence
from bpp_sim.packing.stability import (StackStructure, convex_hull, heightmap_stable,
                                       strictly_inside, support_polygon)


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
