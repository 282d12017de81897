"""HeightmapObserver: the one way the physics env and the agent node turn views into heights."""

import numpy as np
import pytest

from bpp_sim.physics.heightmap import ObservedHeightmap
from bpp_sim.physics.observer import HeightmapObserver, release_reach_cells


def _view(heights, seen=None):
    heights = np.asarray(heights, dtype=np.float32)
    seen = np.ones(heights.shape, bool) if seen is None else np.asarray(seen, bool)
    return ObservedHeightmap(heights, seen, int((~seen).sum()), int(seen.sum()))


def test_a_hidden_cell_keeps_the_earlier_view_where_nothing_changed_near_it():
    obs = HeightmapObserver(1, (12, 4), 0.01, 50, reach_cells=1)
    first = np.zeros((12, 4))
    first[0:2] = 0.20                               # a box at x 0-1
    assert obs.update(0, _view(first))[0, 0] == 20
    # A new box planned at x 6-7; the next view is blind at x 10-11 (behind it) and reads the
    # ray bound there, far above what the camera saw before.
    obs.expect(0, 6, 0, 2, 4, 0.30)
    second = first.copy()
    second[6:8] = 0.30
    second[10:] = 0.40
    seen = np.ones((12, 4), bool)
    seen[10:] = False
    cells = obs.update(0, _view(second, seen))
    assert (cells[10:] == 0).all(), 'nothing can have changed there: the floor it saw'
    assert (cells[6:8] == 30).all() and (cells[0:2] == 20).all()


def test_a_hidden_cell_next_to_an_unexpected_change_takes_the_ray_bound():
    obs = HeightmapObserver(1, (12, 4), 0.01, 50, reach_cells=2)
    obs.update(0, _view(np.zeros((12, 4))))
    obs.expect(0, 0, 0, 2, 4, 0.30)
    second = np.zeros((12, 4))
    second[0:2] = 0.30
    second[8:10] = 0.25                             # a box moved here, which nobody planned
    second[10:] = 0.40
    seen = np.ones((12, 4), bool)
    seen[10:] = False
    cells = obs.update(0, _view(second, seen))
    # Within the release's reach (2 cells) of the change it may have slid under there: the
    # conservative bound; the cells beyond keep the floor.
    assert (cells[10:12] == 40).all()


def test_heights_round_to_cells_and_the_episode_resets():
    obs = HeightmapObserver(2, (3, 3), 0.01, 40, reach_cells=0, height_rounding='up')
    h = np.full((3, 3), 0.2002)                     # a 0.2 m top seen 0.2 mm high
    h[0, 0] = 0.2051
    cells = obs.update(1, _view(h))
    assert cells[1, 1] == 20 and cells[0, 0] == 21 and (obs.cells[0] == 0).all()
    obs.reset()
    assert not obs.cells.any() and not obs.seen.any()
    with pytest.raises(ValueError, match='height_rounding'):
        HeightmapObserver(1, (3, 3), 0.01, 40, 0, height_rounding='down')


def test_a_changed_container_forgets_what_was_seen_of_the_full_one():
    obs = HeightmapObserver(2, (4, 4), 0.01, 50, reach_cells=0)
    full = np.full((4, 4), 0.5)
    obs.update(0, _view(full))
    obs.update(1, _view(full))
    obs.clear(0)
    assert not obs.cells[0].any() and (obs.cells[1] == 50).all()
    # The first view of the empty one: its blind cells have no memory of the full one.
    seen = np.ones((4, 4), bool)
    seen[3] = False
    empty = np.zeros((4, 4))
    empty[3] = 0.1                                  # the ray bound of the blind row
    assert (obs.update(0, _view(empty, seen))[3] == 10).all()


def test_release_reach_is_the_lean_plus_the_slide_in_whole_cells():
    assert release_reach_cells(0.01, 0.01, 0.04) == 5
    assert release_reach_cells(0.02, 0.01, 0.04) == 3
