"""Policy registry and the heuristics: feasible choices, the documented scores."""

import numpy as np
import pytest

from bpp_agent.policy import LEARNT, Policy, make_policy, policy_names
from bpp_sim.packing.candidates import heightmaps_after
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.reward import window_sums

HEURISTICS = [n for n in policy_names() if n not in LEARNT]


def test_unknown_policy_is_a_clear_error():
    with pytest.raises(ValueError, match='unknown policy'):
        make_policy('nope')


@pytest.mark.parametrize('name', HEURISTICS)
def test_heuristics_choose_feasible_candidates(name):
    env = StructuredPacking(PackingConfig(stability='com', candidates='extreme',
                                          n_containers=2, multi_container='on-demand'))
    policy = make_policy(name)
    assert isinstance(policy, Policy) and policy.name == name
    obs, info = env.reset(seed=3)
    policy.reset(3)
    done = False
    while not done:
        action, score = policy.select(obs, info)
        assert info['action_mask'][action] and np.isfinite(score)
        obs, _, done, _, info = env.step(action)
    assert env.utilization() > 0


def test_dbl_and_hm_scores_match_brute_force():
    env = StructuredPacking(PackingConfig(stability='flat', candidates='grid'))
    obs, info = env.reset(seed=5)
    for _ in range(6):
        obs, _, _, _, info = env.step(make_policy('first-fit').select(obs, info)[0])
    c, mask = info['candidates'], info['action_mask']
    idx = np.flatnonzero(mask)
    after = heightmaps_after(obs['heightmaps'], c)
    hm_cost = c.x[idx] + c.y[idx] + 100.0 * after[idx].reshape(len(idx), -1).sum(axis=1)
    assert make_policy('hm').select(obs, info)[0] == idx[np.argmin(hm_cost)]
    dbl_cost = c.x[idx] + c.y[idx] + 100.0 * c.z[idx]
    assert make_policy('dbl').select(obs, info)[0] == idx[np.argmin(dbl_cost)]


def test_window_sums():
    hm = np.arange(20).reshape(4, 5)
    got = window_sums(hm, np.array([0, 1]), np.array([0, 2]), np.array([2, 3]),
                      np.array([3, 2]))
    assert got.tolist() == [hm[0:2, 0:3].sum(), hm[1:4, 2:4].sum()]


def test_random_policy_is_seeded():
    env = StructuredPacking(PackingConfig())
    obs, info = env.reset(seed=0)
    picks = [make_policy('random', seed=9).select(obs, info)[0] for _ in range(2)]
    assert picks[0] == picks[1]


def test_bin_next_fit_moves_on_and_never_back():
    env = StructuredPacking(PackingConfig(n_containers=3, multi_container='on-demand',
                                          stability='flat', candidates='extreme'))
    policy = make_policy('bin-next-fit')
    obs, info = env.reset(seed=1)
    policy.reset()
    last = 0
    done = False
    while not done:
        action, _ = policy.select(obs, info)
        c = int(info['candidates'].container[action])
        assert c >= last
        last = c
        obs, _, done, _, info = env.step(action)
