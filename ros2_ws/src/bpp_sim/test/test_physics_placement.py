"""release_lean: the release offset toward the wall or neighbour a box is planned against,
shared by the direct-mode physics env and the agent node."""

from hypothesis import given, settings, strategies as st
import numpy as np

from bpp_sim.physics.placement import release_lean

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
