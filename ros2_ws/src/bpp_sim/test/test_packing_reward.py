"""The paper's reward terms and the terminal-reward spreading."""

import numpy as np
import pytest

from bpp_sim.packing.reward import (hole_volumes, reward_terms, shaped_reward,
                                    spread_terminal_reward, terminal_reward)


def test_terms_on_a_hand_case():
    before = np.zeros((4, 4), dtype=np.int32)
    before[0, 0] = 2  # a post under one corner: the new box rests on it, leaving holes
    after = before.copy()
    after[0:2, 0:2] = 3  # a 2x2x1 box dropped to z=2
    t = reward_terms(before, after, 0, 0, 2, 2, 2, 1, height=4)
    assert t['box'] == pytest.approx(4 / 64)
    assert t['hole'] == pytest.approx(6 / 64)  # 3 cells x 2 empty under the box
    assert t['std'] == pytest.approx(1 / np.std(after / 4))
    # Sides: x+ side 2 cells, y+ side 2 cells, all at height 0, step 3 -> mean 3/4.
    assert t['gradient'] == pytest.approx(0.75)
    r = shaped_reward(t, (1, 1, 0.01, 0.1))
    assert r == pytest.approx(4 / 64 - 6 / 64 + 0.01 * t['std'] - 0.075)


def test_hole_volumes_of_many_placements_match_one_by_one():
    rng = np.random.default_rng(3)
    hm = rng.integers(0, 6, (7, 5))
    x, y = rng.integers(0, 4, 40), rng.integers(0, 3, 40)
    dx, dy = rng.integers(1, 4, 40), rng.integers(1, 3, 40)
    z = np.array([hm[a:a + b, c:c + d].max() for a, b, c, d in zip(x, dx, y, dy)])
    expected = [(z[i] - hm[x[i]:x[i] + dx[i], y[i]:y[i] + dy[i]]).sum() for i in range(40)]
    got = hole_volumes(hm, x, y, z, dx, dy)
    assert got.tolist() == expected and (got >= 0).all() and got.max() > 0
    volume = hm.size * 10
    for i in range(40):  # the same v_hole as the reward's term
        after = hm.copy()
        after[x[i]:x[i] + dx[i], y[i]:y[i] + dy[i]] = z[i] + 1
        term = reward_terms(hm, after, x[i], y[i], z[i], dx[i], dy[i], 1, height=10)['hole']
        assert term * volume == pytest.approx(got[i])


def test_std_is_guarded_on_a_level_surface():
    flat = np.full((3, 3), 2, dtype=np.int32)
    t = reward_terms(np.zeros((3, 3), dtype=np.int32), flat, 0, 0, 0, 3, 3, 2, height=4,
                     std_floor=0.05)
    assert t['std'] == pytest.approx(20.0) and t['gradient'] == 0.0


def test_spread_terminal_reward():
    out = spread_terminal_reward([0.1, 0.2, 0.3], terminal=0.5, discount=0.99)
    np.testing.assert_allclose(out, [0.1 + 0.5 * 0.99 ** 2, 0.2 + 0.5 * 0.99, 0.3 + 0.5])
    assert terminal_reward(250, 1000) == 0.25
