"""Candidate generators, masks, truncation and heightmaps_after."""

import numpy as np
import pytest

from bpp_sim.packing.candidates import (drop_heights, extreme_positions, heightmap_candidates,
                                        heightmaps_after, oriented_sizes)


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
        heightmap_candidates(np.zeros((3, 3)), (1, 1, 1), 3, generator='corners')
