"""Unit tests of the DQN pieces that need no environment: network, targets, replay, config."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from bpp_agent.dqn.config import ConfigError, DQNConfig, NetworkSettings, config_from_dict
from bpp_agent.dqn.learning import (gradient_step, linear_epsilon, n_step_returns,
                                    td_targets, update_target)
from bpp_agent.dqn.network import QNetwork, pooled_afterstates
from bpp_agent.dqn.replay import ReplayMemory
from bpp_sim.packing.candidates import Candidates, heightmaps_after


def _rects(rows):
    return torch.tensor(rows, dtype=torch.float32)


def afterstates(hm, rects):
    """The core's believed heightmaps after each rect (N, 6) on one map (L, W): (N, L, W)."""
    r = rects.numpy().astype(np.int32)
    n = len(r)
    cands = Candidates(np.zeros(n, np.int32), r[:, 0], r[:, 1], r[:, 4], np.zeros(n, np.int32),
                       r[:, [2, 3, 5]], n)
    return torch.from_numpy(heightmaps_after(hm.numpy(), cands))


def _resting(hm, rects):
    """rects with z set to the highest cell under each footprint, as the core's candidates."""
    rects = rects.clone()
    for idx in np.ndindex(*rects.shape[:-1]):
        x, y, lx, wy = (int(v) for v in rects[idx][:4])
        rects[idx][4] = hm[idx[:-1]][x:x + lx, y:y + wy].max()
    return rects


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), pool=st.integers(1, 4), grid=st.sampled_from(
    [(10, 10), (7, 5), (12, 8), (9, 13)]))
def test_pooled_afterstates_equal_pooling_the_afterstates(seed, pool, grid):
    gen = torch.Generator().manual_seed(seed)
    hm = torch.randint(0, 6, grid, generator=gen).float()
    n = 8
    lx = torch.randint(1, grid[0] + 1, (n,), generator=gen)
    wy = torch.randint(1, grid[1] + 1, (n,), generator=gen)
    x = (torch.rand(n, generator=gen) * (grid[0] - lx + 1)).floor()
    y = (torch.rand(n, generator=gen) * (grid[1] - wy + 1)).floor()
    h = torch.randint(1, 4, (n,), generator=gen)
    rects = _resting(hm, torch.stack([x, y, lx, wy, torch.zeros(n), h], -1).float())
    net_pool = torch.nn.MaxPool2d(pool, ceil_mode=True)
    literal = net_pool(afterstates(hm, rects).unsqueeze(1) / 9).squeeze(1)
    pooled = net_pool(hm[None, None] / 9).squeeze(1).expand(n, -1, -1)
    assert torch.allclose(pooled_afterstates(pooled, rects, pool, 9.0), literal)


def test_afterstates_raise_only_the_footprint():
    hm = torch.zeros(4, 5)
    hm[0, 0] = 2
    after = afterstates(hm, _rects([[0, 0, 2, 3, 2, 1], [3, 4, 1, 1, 0, 4]]))
    assert after.shape == (2, 4, 5)
    expected = hm.clone()
    expected[0:2, 0:3] = 3
    assert torch.equal(after[0], expected)
    assert after[1, 3, 4] == 4 and after[1].sum() == 2 + 4


@pytest.mark.parametrize('grid,pool', [((10, 10), 2), ((120, 80), 2), ((7, 5), 3)])
def test_paper_network_shapes(grid, pool):
    net = QNetwork(grid, 10, NetworkSettings(pool=pool))
    linears = [m for m in net.mlp if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [800, 400, 200, 1]
    assert linears[0].in_features == 2 * math.ceil(grid[0] / pool) * math.ceil(grid[1] / pool)
    hm = torch.zeros(3, *grid)
    rects = torch.zeros(3, 5, 6)
    rects[..., 2:4] = 1
    rects[..., 5] = 1
    mask = torch.zeros(3, 5, dtype=torch.bool)
    mask[0, :2] = True
    mask[2, 4] = True
    q = net(hm, rects, mask)
    assert q.shape == (3, 5)
    assert torch.isfinite(q[mask]).all() and torch.isinf(q[~mask]).all()


def test_batched_scores_equal_one_by_one():
    torch.manual_seed(0)
    net = QNetwork((6, 6), 6, NetworkSettings(inputs='multi', next_boxes=2))
    hm = torch.randint(0, 4, (1, 6, 6)).float()
    rects = _rects([[[0, 0, 2, 2, 3, 1], [2, 2, 3, 1, 1, 2], [4, 4, 2, 2, 0, 3]]])
    ahead = torch.rand(1, 2, 3) * 5
    mask = torch.ones(1, 3, dtype=torch.bool)
    q_all = net(hm, rects, mask, ahead)
    for j in range(3):
        q_one = net(hm, rects[:, j:j + 1], mask[:, :1], ahead)
        assert torch.allclose(q_all[0, j], q_one[0, 0], atol=1e-6)


def test_split_first_layer_equals_the_concatenated_network():
    """forward() splits the first layer by input block; it must equal Fig. 7 computed
    literally: concat(h, h') -> max-pool -> flatten (+ extras) -> MLP."""
    torch.manual_seed(1)
    net = QNetwork((6, 4), 5, NetworkSettings(inputs='multi', next_boxes=1))
    hm = torch.randint(0, 4, (2, 6, 4)).float()
    rects = _resting(hm, _rects([[[0, 0, 2, 2, 3, 1], [1, 2, 3, 2, 1, 2]],
                                 [[4, 0, 2, 4, 2, 3], [0, 0, 1, 1, 0, 1]]]))
    ahead = torch.rand(2, 1, 3) * 4
    q = net(hm, rects, torch.ones(2, 2, dtype=torch.bool), ahead)
    for b in range(2):
        for j in range(2):
            after = afterstates(hm[b], rects[b, j:j + 1])[0]
            maps = torch.stack((hm[b], after)).unsqueeze(0) / 5
            flat = net.pool(maps).flatten(1)
            extra = torch.cat([rects[b, j, [2, 3, 5]] / torch.tensor([6.0, 4, 5]),
                               rects[b, j, [0, 1, 4]] / torch.tensor([6.0, 4, 5]),
                               ahead[b, 0] / torch.tensor([6.0, 4, 5])])
            ref = net.mlp(torch.cat([flat[0], extra]).unsqueeze(0))
            assert torch.allclose(q[b, j], ref[0, 0], atol=1e-5)


@pytest.mark.parametrize('grid,pool', [((10, 10), 1), ((7, 5), 1), ((12, 8), 2)])
def test_conv_trunk_equals_its_literal_computation(grid, pool):
    """network.conv: 3x3 convolutions (the last stride 2) over the pooled [h, h'] of each
    candidate, then the FC layers on the flattened features and the extras."""
    torch.manual_seed(2)
    settings = NetworkSettings(inputs='multi', next_boxes=1, pool=pool, conv=(4, 6))
    net = QNetwork(grid, 5, settings)
    first = next(m for m in net.mlp if isinstance(m, torch.nn.Linear))
    cells = [math.ceil(g / pool) for g in grid]
    assert first.in_features == 6 * math.ceil(cells[0] / 2) * math.ceil(cells[1] / 2) + 9
    hm = torch.randint(0, 4, (2, *grid)).float()
    rects = _resting(hm, _rects([[[0, 0, 2, 2, 3, 1], [1, 2, 3, 2, 1, 2]],
                                 [[4, 0, 2, 4, 2, 3], [0, 0, 1, 1, 0, 1]]]))
    ahead = torch.rand(2, 1, 3) * 4
    mask = torch.tensor([[True, True], [False, True]])
    q = net(hm, rects, mask, ahead)
    assert torch.isinf(q[1, 0])
    scale = torch.tensor([float(grid[0]), grid[1], 5])
    c1, c2 = [m for m in net.conv if isinstance(m, torch.nn.Conv2d)]
    for b, j in ((0, 0), (0, 1), (1, 1)):
        after = afterstates(hm[b], rects[b, j:j + 1])[0]
        maps = net.pool(torch.stack((hm[b], after)).unsqueeze(0) / 5)
        feat = torch.relu(torch.nn.functional.conv2d(maps, c1.weight, c1.bias, padding=1))
        feat = torch.relu(torch.nn.functional.conv2d(feat, c2.weight, c2.bias, stride=2,
                                                     padding=1))
        extra = torch.cat([rects[b, j, [2, 3, 5]] / scale, rects[b, j, [0, 1, 4]] / scale,
                           ahead[b, 0] / scale])
        ref = net.mlp(torch.cat([feat.flatten(), extra]).unsqueeze(0))
        assert torch.allclose(q[b, j], ref[0, 0], atol=1e-5)


def test_conv_config_round_trips_and_rejects_bad_channels():
    config = config_from_dict({'network': {'conv': [16, 32], 'pool': 1}})
    assert config.network.conv == (16, 32)
    assert config_from_dict(config.to_dict()).network.conv == (16, 32)
    assert config_from_dict({}).network.conv == ()
    with pytest.raises(ConfigError, match='network.conv'):
        config_from_dict({'network': {'conv': [16, 0]}})


def test_multi_input_sees_box_dims_the_paper_net_does_not():
    net = QNetwork((4, 4), 4, NetworkSettings(inputs='multi', position=False))
    assert net.n_extra_features() == 3
    assert QNetwork((4, 4), 4, NetworkSettings()).n_extra_features() == 0


def test_td_target_and_double_dqn():
    reward = torch.tensor([1.0, 0.5, 0.2])
    discount = torch.tensor([0.9, 0.0, 0.9])
    inf = -math.inf
    q_target = torch.tensor([[1.0, 3.0, inf], [5.0, 5.0, 5.0], [inf, inf, inf]])
    q_online = torch.tensor([[2.0, 0.0, inf], [0.0, 0.0, 0.0], [inf, inf, inf]])
    y = td_targets(reward, discount, q_online, q_target, double_dqn=False)
    assert torch.allclose(y, torch.tensor([1.0 + 0.9 * 3.0, 0.5, 0.2]))
    y2 = td_targets(reward, discount, q_online, q_target, double_dqn=True)
    assert torch.allclose(y2, torch.tensor([1.0 + 0.9 * 1.0, 0.5, 0.2]))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=1, max_size=20), st.integers(1, 5),
       st.floats(0, 1))
def test_n_step_returns_match_the_definition(rewards, n, gamma):
    returns, discounts, last = n_step_returns(np.array(rewards), gamma, n)
    steps = len(rewards)
    for t in range(steps):
        expected = sum(gamma ** i * rewards[t + i] for i in range(min(n, steps - t)))
        assert returns[t] == pytest.approx(expected, abs=1e-5)
        assert discounts[t] == pytest.approx(gamma ** n if t + n < steps else 0.0)
        assert last[t] == min(t + n - 1, steps - 1)


def test_epsilon_schedule():
    assert linear_epsilon(0, 1.0, 0.1, 100) == 1.0
    assert linear_epsilon(50, 1.0, 0.1, 100) == pytest.approx(0.55)
    assert linear_epsilon(10_000, 1.0, 0.1, 100) == pytest.approx(0.1)


def _fill(replay, n, rng):
    for _ in range(n):
        replay.add(rng.random((3, 3)), np.array([0, 0, 1, 1, 0, 1]), np.zeros((1, 3)),
                   1.0, 0.0, rng.random((3, 3)), np.ones((4, 6)),
                   np.array([1, 0, 0, 0], bool), np.zeros((1, 3)))


def test_replay_ring_buffer_and_resume():
    rng = np.random.default_rng(0)
    replay = ReplayMemory(5, (3, 3), 4, 0, seed=1)
    _fill(replay, 7, rng)
    assert len(replay) == 5 and replay.cursor == 2
    batch = replay.sample(8)
    assert batch['heightmap'].shape == (8, 3, 3) and batch['next_rects'].shape == (8, 4, 6)
    copy = ReplayMemory(5, (3, 3), 4, 0, seed=99)
    copy.load_state_dict(replay.state_dict())
    assert torch.equal(copy.sample(4)['heightmap'], replay.sample(4)['heightmap'])
    with pytest.raises(ValueError, match='empty'):
        ReplayMemory(2, (3, 3), 4, 0).sample(1)


def test_gradient_steps_fit_fixed_targets():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    replay = ReplayMemory(64, (3, 3), 4, 0, seed=1)
    _fill(replay, 64, rng)
    net = QNetwork((3, 3), 3, NetworkSettings(pool=1, hidden=(32, 16)))
    target = QNetwork((3, 3), 3, NetworkSettings(pool=1, hidden=(32, 16)))
    update_target(net, target, 1.0)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    losses = [gradient_step(net, target, opt, replay.sample(32), True, 1.0, 10.0)[0]
              for _ in range(200)]
    assert np.mean(losses[-20:]) < 0.1 * np.mean(losses[:5])


def test_config_errors_name_the_key():
    assert config_from_dict({}) == DQNConfig()
    with pytest.raises(ConfigError, match='train.bogus'):
        config_from_dict({'train': {'bogus': 1}})
    with pytest.raises(ConfigError, match='network.inputs'):
        config_from_dict({'network': {'inputs': 'cnn'}})
    with pytest.raises(ConfigError, match='train.batch_size'):
        config_from_dict({'train': {'batch_size': 'many'}})
    with pytest.raises(ConfigError, match='unknown section'):
        config_from_dict({'model': {}})
    cfg = config_from_dict({'env': {'grid': [4, 6]}, 'train': {'double_dqn': True}})
    assert cfg.env.grid == (4, 6) and cfg.train.double_dqn
    assert config_from_dict(cfg.to_dict()) == cfg


def test_reward_betas_reach_the_env_and_default_to_the_cores():
    from bpp_sim.packing.reward import DEFAULT_BETAS

    from bpp_agent.dqn.train import make_packing_env

    assert DQNConfig().env.reward_betas == DEFAULT_BETAS
    cfg = config_from_dict({'env': {'reward_betas': [1, 1, 0, 0.1]}})
    assert cfg.env.reward_betas == (1.0, 1.0, 0.0, 0.1)
    assert all(isinstance(b, float) for b in cfg.env.reward_betas)
    assert make_packing_env(cfg).config.reward_betas == (1.0, 1.0, 0.0, 0.1)
    assert config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match='env.reward_betas'):
        config_from_dict({'env': {'reward_betas': [1.0, 1.0, 0.0]}})
    with pytest.raises(ConfigError, match='env.reward_betas'):
        config_from_dict({'env': {'reward_betas': [1.0, 'flat', 0.0, 0.1]}})
