"""Candidate generators, masks, truncation and heightmaps_after."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bpp_sim.packing.candidates import (corner_positions, drop_heights,
                                        extreme_positions, heightmap_candidates,
                                        heightmaps_after, oriented_sizes, snap_positions)
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.sequence import Box, Sequence


def test_drop_heights_is_the_window_max():
    rng = np.random.default_rng(0)
    hm = rng.integers(0, 9, (7, 5))
    z = drop_heights(hm, 3, 2)
    assert z.shape == (5, 4)
    for x in range(5):
        for y in range(4):
            assert z[x, y] == hm[x:x + 3, y:y + 2].max()


def test_extreme_points_on_an_empty_bin_is_the_origin():
    xs, ys = extreme_positions(drop_heights(np.zeros((10, 10), dtype=int), 3, 3))
    assert list(zip(xs, ys)) == [(0, 0)]


def test_extreme_points_against_a_box():
    hm = np.zeros((10, 10), dtype=int)
    hm[:4, :3] = 5  # a box in the corner
    pts = set(zip(*extreme_positions(drop_heights(hm, 2, 2))))
    assert (4, 0) in pts and (0, 3) in pts and (0, 0) in pts


def test_orientations_skip_duplicates():
    assert len(oriented_sizes((2, 2, 3), 'yaw')) == 1
    assert len(oriented_sizes((1, 2, 3), 'all')) == 6
    assert len(oriented_sizes((2, 2, 2), 'all')) == 1


def test_stateless_candidates_and_after():
    hm = np.zeros((6, 6), dtype=np.int32)
    hm[:3, :3] = 2
    cands, mask = heightmap_candidates(hm, (3, 2, 2), 6, rule='flat', generator='grid')
    assert cands.count == len(mask) == 4 * 5 + 5 * 4
    after = heightmaps_after(hm, cands)
    for i in np.flatnonzero(mask):
        c = cands.at(i)
        dx, dy, dz = c['size']
        assert (after[i][c['x']:c['x'] + dx, c['y']:c['y'] + dy] == c['z'] + dz).all()
        assert hm[c['x']:c['x'] + dx, c['y']:c['y'] + dy].min() == c['z']  # flat


def test_truncation_keeps_feasible_first():
    hm = np.zeros((6, 6), dtype=np.int32)
    hm[:, :4] = 5  # only y >= 4 is low enough for a tall box
    full, full_mask = heightmap_candidates(hm, (1, 1, 3), 6, rule='none', generator='grid',
                                           orientations='none')
    cut, cut_mask = heightmap_candidates(hm, (1, 1, 3), 6, rule='none', generator='grid',
                                         orientations='none', max_candidates=12)
    assert full_mask.sum() == 12 and cut_mask.all()
    assert set(zip(cut.x, cut.y)) == set(zip(full.x[full_mask], full.y[full_mask]))


def test_stateless_refuses_structure_rules():
    with pytest.raises(ValueError, match='heightmap alone'):
        heightmap_candidates(np.zeros((3, 3)), (1, 1, 1), 3, rule='stack')
    with pytest.raises(ValueError, match='placement history'):
        heightmap_candidates(np.zeros((3, 3)), (1, 1, 1), 3, generator='corners-remembered')
    with pytest.raises(ValueError, match='>= 0 cells'):
        heightmap_candidates(np.zeros((3, 3)), (1, 1, 1), 3, tolerance=-1)


def _corner_reference(hm):
    """Scalar reference: a vertex is a corner unless its cell edges are none or one straight
    line (outside the walls counts as one more height)."""
    length, width = hm.shape

    def h(i, j):
        return hm[i, j] if 0 <= i < length and 0 <= j < width else None

    out = []
    for b in range(width):
        for a in range(length):
            q00, q10, q01, q11 = h(a - 1, b - 1), h(a, b - 1), h(a - 1, b), h(a, b)
            v_low, v_high = q00 != q10, q01 != q11
            h_low, h_high = q00 != q01, q10 != q11
            edges = (v_low, v_high, h_low, h_high)
            if not any(edges) or edges in ((True, True, False, False),
                                           (False, False, True, True)):
                continue
            out.append((a, b))
    return out


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 12), st.integers(1, 12),
       st.sampled_from([1, 2, 4]))
def test_corner_positions_match_a_scalar_reference(seed, length, width, levels):
    hm = np.random.default_rng(seed).integers(0, levels, (length, width))
    assert list(zip(*corner_positions(hm))) == _corner_reference(hm)


def test_corners_of_one_box_are_the_papers_points_in_its_order():
    hm = np.zeros((10, 8), dtype=np.int32)
    assert list(zip(*corner_positions(hm))) == [(0, 0)]
    hm[:3, :2] = 4
    assert list(zip(*corner_positions(hm))) == [(0, 0), (3, 0), (0, 2), (3, 2)]


@st.composite
def _floor_layouts(draw):
    """Boxes on the floor of a small bin, none overlapping, all of different heights (so no
    two plateaus merge and no top is hidden): where the remembered list is right."""
    length, width = draw(st.integers(4, 12)), draw(st.integers(4, 12))
    rects, taken = [], np.zeros((length, width), dtype=bool)
    for _ in range(draw(st.integers(1, 6))):
        dx, dy = draw(st.integers(1, length)), draw(st.integers(1, width))
        x, y = draw(st.integers(0, length - dx)), draw(st.integers(0, width - dy))
        if taken[x:x + dx, y:y + dy].any():
            continue
        taken[x:x + dx, y:y + dy] = True
        rects.append((x, y, dx, dy))
    return length, width, rects


@settings(max_examples=100, deadline=None)
@given(_floor_layouts(), st.sampled_from(['flat', 'com', 'stack', 'support-ratio']),
       st.integers(1, 5), st.integers(1, 5), st.integers(1, 4))
def test_observed_corners_give_the_remembered_lists_candidates_where_it_is_right(
        layout, rule, bl, bw, bh):
    """The paper's remembered list holds, per box, its origin (it was placed at a point of the
    list) and (x+dx, y), (x, y+dy), (x+dx, y+dy). With every box's top in view and no two at
    one height, the corners read off the heightmap are those points, and both generators
    give the same candidates and masks for the next box under every rule."""
    length, width, rects = layout
    height = len(rects) + 6
    boxes = [Box(f'b{i}', (dx, dy, i + 1)) for i, (_, _, dx, dy) in enumerate(rects)]
    boxes.append(Box('next', (min(bl, length), min(bw, width), bh)))
    seq = Sequence(container=(length, width, height), boxes=boxes)
    envs = []
    for gen in ('corners', 'corners-remembered'):
        env = StructuredPacking(PackingConfig(stability=rule, candidates=gen, lookahead=0)
                                .for_sequence(seq))
        env.reset(options={'sequence': seq})
        for i, (x, y, dx, dy) in enumerate(rects):
            env._update_belief(0, x, y, (dx, dy, i + 1), i)
            env.corner_points[0].append((x, y))  # where the paper placed it: in its list
            env.index = i + 1
        env._compute_candidates()
        envs.append(env)
    observed, remembered = envs
    assert set(zip(*corner_positions(observed.heightmaps[0]))) == \
        set(p for p in remembered.corner_points[0])
    a, b = observed._cands, remembered._cands
    got = {(int(a.orientation[i]), int(a.x[i]), int(a.y[i]), int(a.z[i]), bool(observed._mask[i]))
           for i in range(a.count)}
    want = {(int(b.orientation[i]), int(b.x[i]), int(b.y[i]), int(b.z[i]),
             bool(remembered._mask[i])) for i in range(b.count)}
    assert got == want


def test_corners_follow_a_box_that_landed_off_plan():
    """The remembered list keeps the planned corner; the heightmap's corners move with the
    box (here it settled one cell further along x than planned)."""
    hm = np.zeros((10, 10), dtype=np.int32)
    hm[1:5, 0:3] = 3      # planned at x = 0, landed at x = 1
    pts = set(zip(*corner_positions(hm)))
    assert (5, 0) in pts and (4, 0) not in pts and (1, 3) in pts


def test_a_one_cell_step_is_level_within_the_tolerance():
    hm = np.zeros((8, 8), dtype=np.int32)
    hm[:4, :4] = 5
    hm[:4, 3] = 6     # a neighbour's edge one cell higher under the footprint
    for rule in ('flat', 'support-ratio', 'com'):
        _, strict = heightmap_candidates(hm, (4, 4, 1), 10, rule=rule, generator='grid',
                                         orientations='none')
        cands, tol = heightmap_candidates(hm, (4, 4, 1), 10, rule=rule, generator='grid',
                                          orientations='none', tolerance=1)
        at0 = [i for i in range(cands.count) if cands.x[i] == 0 and cands.y[i] == 0][0]
        assert not strict[at0] and tol[at0], rule
        assert cands.z[at0] == 6   # it rests on the highest cell: nothing overlaps
    _, two = heightmap_candidates(np.where(hm == 6, 7, hm), (4, 4, 1), 10, rule='flat',
                                  generator='grid', orientations='none', tolerance=1)
    assert not two[0]   # a two-cell step is not level


def test_the_stack_rule_counts_a_support_within_the_tolerance():
    seq = Sequence(container=(8, 8, 10), boxes=[Box('a', (4, 8, 3)), Box('b', (4, 8, 2)),
                                                Box('c', (8, 8, 1))])
    for tolerance, ok in ((0.0, False), (0.01, True)):
        cfg = PackingConfig(stability='stack', candidates='grid', orientations='none',
                            resolution=0.01, level_tolerance=tolerance).for_sequence(seq)
        env = StructuredPacking(cfg)
        env.reset(options={'sequence': seq})
        env.tolerance = cfg.tolerance_cells(True)   # this test's cells stand for centimetres
        env.structures[0].tolerance = env.tolerance
        env._update_belief(0, 0, 0, (4, 8, 3), 0)
        env._update_belief(0, 4, 0, (4, 8, 2), 1)
        env.index = 2
        env._compute_candidates()
        at0 = [i for i in range(env._cands.count) if env._cands.x[i] == 0][0]
        assert bool(env._mask[at0]) == ok


def test_snap_reaches_onto_a_neighbours_edge_cell():
    hm = np.zeros((10, 10), dtype=np.int32)
    hm[:4, :] = 4                      # a neighbour up to x = 4; its last column x = 3
    xs, ys, zs = snap_positions(hm, np.array([4, 6]), np.array([0, 2]), 3, 2, 1)
    assert list(zip(xs, ys, zs)) == [(3, 0, 0)]   # onto the edge cell; x = 6 touches nothing
    # Only onto cells the camera saw partly free: a neighbour filling its edge cell is no
    # place to slide into.
    partly = np.zeros_like(hm, dtype=bool)
    assert len(snap_positions(hm, np.array([4]), np.array([0]), 3, 2, 1, partly)[0]) == 0
    partly[3, 0] = True                # one of the two rows is full
    assert len(snap_positions(hm, np.array([4]), np.array([0]), 3, 2, 1, partly)[0]) == 0
    partly[3, :] = True
    assert len(snap_positions(hm, np.array([4]), np.array([0]), 3, 2, 1, partly)[0]) == 1
    cands, mask = heightmap_candidates(hm, (3, 2, 1), 10, rule='flat', generator='extreme',
                                       orientations='none', snap=1, snap_onto=~partly)
    assert not any((cands.x[i], cands.z[i]) == (3, 0) for i in range(cands.count))
    hm[:3, :] = 0                      # a one-cell spike is no edge
    assert len(snap_positions(hm, np.array([4]), np.array([0]), 3, 2, 1)[0]) == 0
    hm[:4, :] = 4
    cands, mask = heightmap_candidates(hm, (3, 2, 1), 10, rule='flat', generator='extreme',
                                       orientations='none', snap=1)
    got = {(cands.at(i)['x'], cands.at(i)['y'], cands.at(i)['z']) for i in range(cands.count)
           if mask[i]}
    assert (3, 0, 0) in got and (4, 0, 0) in got
    after = heightmaps_after(hm, cands)
    i = [i for i in range(cands.count) if (cands.x[i], cands.z[i]) == (3, 0)][0]
    assert (after[i][3:6, 0:2] == 1).all()   # planned on the floor, over the edge cell
