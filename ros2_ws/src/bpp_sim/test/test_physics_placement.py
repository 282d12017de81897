"""release_lean: the release offset toward the wall or neighbour a box is planned against,
shared by the direct-mode physics env and the agent node; clear_release: the offset nearest it
that keeps a box lowered straight down clear of the walls and the observed points."""

from hypothesis import given, settings, strategies as st
import numpy as np

import pytest

from bpp_sim.physics.placement import clear_release, release_lean

CELL = 0.01
PUSH = 0.01


def _floor(length=10, width=8):
    return np.zeros((length, width), dtype=np.float32)


def test_against_the_minus_walls_it_leans_into_the_corner():
    assert release_lean(_floor(), 0, 0, 3, 3, 0.0, CELL, PUSH) == (-PUSH, -PUSH)


def test_on_open_floor_it_is_released_as_planned():
    assert release_lean(_floor(), 3, 3, 3, 3, 0.0, CELL, PUSH) == (0.0, 0.0)


def test_touching_only_the_plus_sides_it_slides_toward_them():
    h = _floor()
    h[7:10, 7] = 0.3         # the +x wall (x + dx = 10) and a +y neighbour (y + dy = 7)
    assert release_lean(h, 7, 4, 3, 3, 0.0, CELL, PUSH) == (PUSH, PUSH)
    assert release_lean(h, 7, 4, 3, 3, 0.0, CELL, PUSH, slide_any_side=False) == (0.0, 0.0)


def test_a_neighbour_on_minus_x_wins_over_the_plus_x_wall():
    h = _floor()
    h[6, 5:8] = 0.3
    assert release_lean(h, 7, 5, 3, 3, 0.0, CELL, PUSH) == (-PUSH, PUSH)


def test_a_neighbour_counts_only_standing_more_than_half_a_cell_above_the_bottom():
    h = _floor()
    h[2, 3:6] = 0.2          # a stack the box stands beside...
    h[3:6, 3:6] = 0.2        # ...at the same height as the surface it is set on
    assert release_lean(h, 3, 3, 3, 3, 0.2, CELL, PUSH) == (0.0, 0.0)
    h[2, 3:6] = 0.2 + 0.5 * CELL + 0.001
    assert release_lean(h, 3, 3, 3, 3, 0.2, CELL, PUSH) == (-PUSH, 0.0)
    h[2, 3:6] = 0.2 + 0.5 * CELL - 0.001
    assert release_lean(h, 3, 3, 3, 3, 0.2, CELL, PUSH) == (0.0, 0.0)


def test_one_cell_of_a_neighbour_along_the_side_is_enough():
    h = _floor()
    h[4, 2] = 0.3            # one cell beside the -y side (y - 1 = 2) of x 3..5
    assert release_lean(h, 3, 3, 3, 3, 0.0, CELL, PUSH) == (0.0, -PUSH)
    h[6, 2] = 0.3            # diagonal to the footprint only: no change
    h[6, 6] = 0.3
    assert release_lean(h, 3, 3, 3, 3, 0.0, CELL, PUSH) == (0.0, -PUSH)


def test_no_push_no_lean():
    assert release_lean(_floor(), 0, 0, 3, 3, 0.0, CELL, 0.0) == (0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 10), st.integers(1, 8), st.data(), st.booleans())
def test_the_lean_is_one_push_or_none_per_axis_and_mirrors_with_the_map(dx, dy, data, slide):
    h = data.draw(st.lists(st.sampled_from([0.0, 0.05, 0.3]), min_size=80, max_size=80))
    h = np.array(h, dtype=np.float32).reshape(10, 8)
    x = data.draw(st.integers(0, 10 - dx))
    y = data.draw(st.integers(0, 8 - dy))
    bx, by = release_lean(h, x, y, dx, dy, 0.05, CELL, PUSH, slide)
    assert bx in (-PUSH, 0.0, PUSH) and by in (-PUSH, 0.0, PUSH)
    if not slide:
        assert bx <= 0 and by <= 0
    else:
        # Mirrored in x: a lean toward only one side turns round; toward both it stays -x.
        mx, my = release_lean(h[::-1], 10 - x - dx, y, dx, dy, 0.05, CELL, PUSH, slide)
        assert my == by
        if bx == PUSH:
            assert mx == -PUSH
        elif bx == 0.0:
            assert mx == 0.0


INNER = (1.2, 0.8)


def _top(x0, x1, y0, y1, z, step=0.004):
    """Observed points of a box top over [x0, x1] x [y0, y1] at height z, a pixel apart."""
    x, y = np.meshgrid(np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def test_a_lean_into_the_corner_stops_the_clearance_short_of_the_walls():
    # Planned on cells 0..20 x 0..20 with a 2 cm margin: the box is 0.18 wide, 1 cm off each wall.
    bx, by, clear = clear_release(None, (0.10, 0.10), (0.09, 0.09), 0.0, (-0.01, -0.01), INNER,
                                  reach=0.015, clearance=0.004)
    assert clear and (bx, by) == pytest.approx((-0.006, -0.006))


def test_a_box_planned_a_millimetre_into_a_neighbour_is_moved_off_it():
    """A 0.72 m stack reaches 1.1 mm into the free-looking cell 36; a box planned from that
    cell with a 2 cm margin starts at 0.37: moved to stand the clearance off the stack."""
    stack = _top(0.011, 0.371, 0.011, 0.39, 0.72)
    bx, by, clear = clear_release(stack, (0.55, 0.115), (0.18, 0.105), 0.0, (0.0, 0.0), INNER,
                                  reach=0.015, clearance=0.004)
    assert clear and bx == pytest.approx(0.005, abs=1e-9) and by == 0.0
    # ... and a lean toward it stops there too.
    bx, _, clear = clear_release(stack, (0.55, 0.115), (0.18, 0.105), 0.0, (-0.01, 0.0), INNER,
                                 reach=0.015, clearance=0.004)
    assert clear and bx == pytest.approx(0.005, abs=1e-9)


def test_points_at_or_below_the_bottom_are_not_in_the_way():
    floor = _top(0.0, 1.2, 0.0, 0.8, 0.0)
    support = _top(0.3, 0.6, 0.0, 0.4, 0.2)
    bx, by, clear = clear_release(np.vstack([floor, support]), (0.45, 0.2), (0.1, 0.1), 0.2,
                                  (-0.01, 0.0), INNER, reach=0.015)
    assert clear and (bx, by) == pytest.approx((-0.01, 0.0))


def test_no_clear_offset_in_reach_says_so():
    left, right = _top(0.0, 0.3, 0.0, 0.8, 0.5), _top(0.501, 0.8, 0.0, 0.8, 0.5)
    _, _, clear = clear_release(np.vstack([left, right]), (0.4, 0.4), (0.1, 0.1), 0.0,
                                (0.0, 0.0), INNER, reach=0.01)
    assert not clear


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 0.6), st.floats(0.02, 0.2),
                          st.floats(0.02, 0.2), st.floats(0.0, 0.5)), max_size=5),
       st.floats(0.15, 1.05), st.floats(0.15, 0.65), st.floats(-0.01, 0.01),
       st.floats(-0.01, 0.01))
def test_a_clear_offset_keeps_every_point_and_wall_the_clearance_away(boxes, cx, cy, lx, ly):
    points = np.vstack([_top(x, x + w, y, y + d, z, 0.01) for x, y, w, d, z in boxes]) \
        if boxes else np.zeros((0, 3))
    half, clearance, reach, bottom = (0.1, 0.08), 0.004, 0.015, 0.1
    bx, by, clear = clear_release(points, (cx, cy), half, bottom, (lx, ly), INNER, reach,
                                  clearance)
    assert abs(bx) <= reach + 1e-9 and abs(by) <= reach + 1e-9
    if clear:
        lo = np.array([cx + bx - half[0] - clearance, cy + by - half[1] - clearance])
        hi = np.array([cx + bx + half[0] + clearance, cy + by + half[1] + clearance])
        assert (lo >= -1e-9).all() and hi[0] <= INNER[0] + 1e-9 and hi[1] <= INNER[1] + 1e-9
        high = points[points[:, 2] > bottom + 0.005]
        inside = ((high[:, :2] > lo + 1e-9) & (high[:, :2] < hi - 1e-9)).all(axis=1)
        assert not inside.any()


@pytest.mark.parametrize('reach, clearance, step', [(-0.01, 0.004, 0.001),
                                                    (0.01, -0.001, 0.001), (0.01, 0.004, 0.0)])
def test_clear_release_refuses_negative_reach_or_clearance(reach, clearance, step):
    with pytest.raises(ValueError, match='reach and clearance'):
        clear_release(None, (0.5, 0.4), (0.1, 0.1), 0.0, (0.0, 0.0), INNER, reach, clearance,
                      step=step)
