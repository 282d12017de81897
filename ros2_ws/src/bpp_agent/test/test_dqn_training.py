"""The DQN against the real packing core: terminal reward spread, pooled afterstates vs the core,
and a short training run on a tiny grid whose loss falls and whose greedy policy beats random."""

import numpy as np
import pytest
import torch

from bpp_sim.packing import datasets
from bpp_sim.packing.candidates import heightmaps_after
from bpp_sim.packing.env import PackingConfig, StructuredPacking

from bpp_agent.dqn import train as train_module
from bpp_agent.dqn.checkpoint import build_network
from bpp_agent.dqn.config import config_from_dict
from bpp_agent.dqn.learning import td_targets
from bpp_agent.dqn.network import pooled_afterstates
from bpp_agent.dqn.observation import candidate_rects
from bpp_agent.dqn.policy import DQNPolicy
from bpp_agent.dqn.replay import ReplayMemory
from bpp_agent.dqn.train import Episode, insert_episode
from bpp_agent.policy import make_policy

TINY = (5, 5, 5)


def _tiny_sequence(seed: int):
    return datasets.uniform_boxes(seed, 40, 1, 3, container=TINY, name='tiny')


@pytest.mark.parametrize('pool', [1, 2, 3])
def test_pooled_afterstates_equal_pooling_the_cores_heightmaps_after(pool):
    env = StructuredPacking(PackingConfig(stability='stack', orientations='yaw'))
    obs, info = env.reset(options={'sequence': datasets.generate('rs125', seed=3)})
    rng = np.random.default_rng(0)
    max_pool = torch.nn.MaxPool2d(pool, ceil_mode=True)
    for _ in range(8):
        cands, mask = info['candidates'], info['action_mask']
        hm = obs['heightmaps'][0]
        valid = np.arange(len(cands)) < cands.count
        core = torch.from_numpy(heightmaps_after(hm, cands)[valid].astype(np.float32))
        expected = max_pool(core.unsqueeze(1) / 10).squeeze(1)
        pooled = max_pool(torch.from_numpy(hm).float()[None, None] / 10).squeeze(1)
        rects = torch.from_numpy(candidate_rects(cands)[valid])
        ours = pooled_afterstates(pooled.expand(len(rects), -1, -1), rects, pool, 10.0)
        assert torch.equal(ours, expected)
        obs, _, done, _, info = env.step(int(rng.choice(np.flatnonzero(mask))))
        if done:
            break


def test_terminal_reward_is_spread_back_before_insertion():
    config = config_from_dict({'env': {'grid': [2, 2], 'height': 2},
                               'train': {'rho': 0.5, 'gamma': 0.9, 'n_step': 1}})
    replay = ReplayMemory(10, (2, 2), 3, 1)
    ep = Episode()
    for r in (0.1, 0.2, 0.3):
        ep.heightmap.append(np.zeros((2, 2)))
        ep.rect.append(np.array([0, 0, 1, 1, 0, 1]))
        ep.next_boxes.append(np.zeros((1, 3)))
        ep.reward.append(r)
        ep.next_state.append((np.zeros((2, 2)), np.zeros((3, 6)), np.ones(3, bool),
                              np.zeros((1, 3))))
    insert_episode(replay, ep, utilization=0.8, config=config)
    # T = 0.8 reaches step t with rho^(T-1-t): 0.2, 0.4, 0.8 on top of the step rewards.
    np.testing.assert_allclose(replay.reward[:3], [0.1 + 0.2, 0.2 + 0.4, 0.3 + 0.8], atol=1e-6)
    np.testing.assert_allclose(replay.discount[:3], [0.9, 0.9, 0.0], atol=1e-6)


def _mean_utilization(policy, seeds) -> float:
    env = StructuredPacking(PackingConfig(container_size=TINY, stability='stack',
                                          orientations='yaw', lookahead=1))
    utils = []
    for seed in seeds:
        policy.reset(seed)
        obs, info = env.reset(options={'sequence': _tiny_sequence(seed)})
        done = not info['action_mask'].any()
        while not done:
            action, _ = policy.select(obs, info)
            obs, _, done, truncated, info = env.step(action)
            done = done or truncated
        utils.append(info['utilization'])
    return float(np.mean(utils))


def test_short_training_run_learns(tmp_path, monkeypatch):
    monkeypatch.setattr(train_module, 'make_sequence_factory',
                        lambda config: lambda index: _tiny_sequence(index))
    config = config_from_dict({
        'env': {'grid': [5, 5], 'height': 5, 'train_files': 200, 'lookahead': 1},
        'network': {'pool': 1, 'hidden': [64, 32]},
        'train': {'total_steps': 3000, 'num_envs': 2, 'async_envs': False,
                  'buffer_size': 5000, 'batch_size': 32, 'learning_rate': 1e-3,
                  'learning_starts': 300, 'train_frequency': 2,
                  'target_network_frequency': 200, 'exploration_fraction': 0.5,
                  'checkpoint_every_s': 1e9, 'seed': 3},
    })
    result = train_module.train(config, tmp_path, progress=False)
    assert result['global_step'] >= 3000
    # DQN's TD loss rises while the values grow from zero, so "the loss falls" is measured
    # against what the targets would cost without learning: the trained net's TD loss on a
    # replay sample must be well below that of the best constant prediction (the mean).
    state = torch.load(tmp_path / 'state.pt', weights_only=False)
    replay = ReplayMemory(config.train.buffer_size, (5, 5), 50, 1)
    replay.load_state_dict(state['replay'])
    q_net, target_net = build_network(config), build_network(config)
    q_net.load_state_dict(state['q_net'])
    target_net.load_state_dict(state['target_net'])
    batch = replay.sample(2000)
    with torch.no_grad():
        one = torch.ones(2000, 1, dtype=torch.bool)
        q = q_net(batch['heightmap'], batch['rect'].unsqueeze(1), one,
                  batch['next_boxes']).squeeze(1)
        next_q = target_net(batch['next_heightmap'], batch['next_rects'], batch['next_mask'],
                            batch['next_next_boxes'])
        y = td_targets(batch['reward'], batch['discount'], next_q, next_q, False)
    td_loss = torch.nn.functional.huber_loss(q, y)
    constant_loss = torch.nn.functional.huber_loss(torch.full_like(y, float(y.mean())), y)
    assert td_loss < 0.5 * constant_loss, (float(td_loss), float(constant_loss))
    seeds = range(50_000, 50_040)  # never used in training (files 0..199)
    dqn = _mean_utilization(DQNPolicy(str(tmp_path / 'latest.pt')), seeds)
    rand = _mean_utilization(make_policy('random', seed=0), seeds)
    assert dqn > rand + 0.03, (dqn, rand)


def test_resume_continues_the_step_count(tmp_path, monkeypatch):
    monkeypatch.setattr(train_module, 'make_sequence_factory',
                        lambda config: lambda index: _tiny_sequence(index))
    config = config_from_dict({
        'env': {'grid': [5, 5], 'height': 5, 'train_files': 20},
        'network': {'pool': 1, 'hidden': [16]},
        'train': {'total_steps': 200, 'num_envs': 1, 'async_envs': False,
                  'buffer_size': 500, 'batch_size': 8, 'learning_starts': 50},
    })
    first = train_module.train(config, tmp_path, progress=False)
    config.train.total_steps = 400
    second = train_module.train(config, tmp_path, resume=True, progress=False)
    assert first['global_step'] == 200 and second['global_step'] == 400
    assert second['episodes'] > first['episodes']
    with pytest.raises(FileNotFoundError, match='cannot resume'):
        train_module.train(config, tmp_path / 'nothing', resume=True, progress=False)


def test_sigterm_stops_the_run_and_saves_it(tmp_path, monkeypatch):
    import os
    import signal

    monkeypatch.setattr(train_module, 'make_sequence_factory',
                        lambda config: lambda index: _tiny_sequence(index))
    real_insert, calls = train_module.insert_episode, []

    def insert_then_kill(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:  # as `kill PID` would, in the middle of the run
            os.kill(os.getpid(), signal.SIGTERM)
        return real_insert(*args, **kwargs)

    monkeypatch.setattr(train_module, 'insert_episode', insert_then_kill)
    config = config_from_dict({
        'env': {'grid': [5, 5], 'height': 5, 'train_files': 20},
        'network': {'pool': 1, 'hidden': [16]},
        'train': {'total_steps': 100_000, 'num_envs': 1, 'async_envs': False,
                  'buffer_size': 500, 'batch_size': 8, 'learning_starts': 50,
                  'checkpoint_every_s': 1e9},
    })
    before = signal.getsignal(signal.SIGTERM)
    result = train_module.train(config, tmp_path, progress=False)
    assert 0 < result['global_step'] < 1000 and result['episodes'] == 3
    state = torch.load(tmp_path / 'state.pt', weights_only=False)
    assert state['global_step'] == result['global_step']  # saved although never due
    assert (tmp_path / 'latest.pt').is_file()
    assert signal.getsignal(signal.SIGTERM) is before


def test_policy_scores_each_candidate_in_its_own_container(tmp_path):
    from bpp_agent.dqn.checkpoint import save_policy
    from bpp_agent.dqn.policy import score_candidates

    config = config_from_dict({'network': {'hidden': [32, 16]}})
    torch.manual_seed(0)
    q_net = build_network(config)
    path = tmp_path / 'p.pt'
    save_policy(path, config, q_net)
    policy = make_policy('dqn', checkpoint=str(path))
    env = StructuredPacking(PackingConfig(stability='flat', n_containers=2,
                                          multi_container='parallel'))
    obs, info = env.reset(options={'sequence': datasets.generate('rs125', seed=5)})
    for _ in range(6):  # fill container 0 a bit so the two heightmaps differ
        cands = info['candidates']
        first0 = int(np.flatnonzero(info['action_mask'] & (cands.container == 0))[0])
        obs, _, _, _, info = env.step(first0)
    q = score_candidates(policy.q_net, obs, info)
    cands, mask = info['candidates'], info['action_mask']
    for j in np.flatnonzero(mask)[:10]:
        c = int(cands.container[j])
        with torch.no_grad():
            one = policy.q_net(torch.from_numpy(obs['heightmaps'][c:c + 1]),
                               torch.from_numpy(candidate_rects(cands)[j:j + 1]).unsqueeze(0),
                               torch.ones(1, 1, dtype=torch.bool))
        assert q[j] == pytest.approx(float(one[0, 0]), abs=1e-5)
    assert np.isinf(q[~mask]).all()
    action, score = policy.select(obs, info)
    assert mask[action] and score == pytest.approx(q[mask].max())


def test_each_shipped_checkpoint_reads_the_grid_it_is_listed_for():
    from bpp_agent.dqn.checkpoint import SHIPPED_BY_GRID, default_checkpoint, load_policy

    for grid, name in SHIPPED_BY_GRID.items():
        path = default_checkpoint(grid)
        assert path.name == name
        _, config, _ = load_policy(path)
        assert tuple(config.env.grid) == grid
    assert default_checkpoint() == default_checkpoint((10, 10))
    with pytest.raises(FileNotFoundError, match='no shipped DQN checkpoint for a 7x3 grid'):
        default_checkpoint((7, 3))


def test_policy_refuses_a_heightmap_of_another_grid(tmp_path):
    from bpp_agent.dqn.checkpoint import save_policy

    config = config_from_dict({'network': {'hidden': [8]}})
    path = tmp_path / 'p.pt'
    save_policy(path, config, build_network(config))
    policy = make_policy('dqn', checkpoint=str(path))
    env = StructuredPacking(PackingConfig(container_size=(12, 8, 10)))
    obs, info = env.reset(options={'sequence': datasets.uniform_boxes(0, 10, 1, 3,
                                                                      container=(12, 8, 10))})
    with pytest.raises(ValueError, match=r'reads a 10x10 heightmap, this container is 12x8'):
        policy.select(obs, info)
