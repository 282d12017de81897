"""The candidate-set PPO actor: its features against a hand-made heightmap, the slots against
the core's candidates, masking (a masked slot is never chosen), any grid, the checkpoint round
trip, the policy through the runner and a tiny training run through the one PPO loop."""

import numpy as np
import pytest
import torch

from bpp_sim.packing import datasets
from bpp_sim.packing.candidates import Candidates
from bpp_sim.packing.env import PackingConfig, StructuredPacking

from bpp_agent.dqn.config import ConfigError
from bpp_agent.ppo.candidate_observation import (FEATURES, CandidateSetObservation,
                                                 candidate_features, select_slots,
                                                 state_size)
from bpp_agent.ppo.checkpoint import build_network, load_policy, save_policy
from bpp_agent.ppo.config import config_from_dict
from bpp_agent.ppo.network import MASKED_LOGIT
from bpp_agent.ppo.policy import MapPolicy
from bpp_agent.runner import pack_sequence

NETWORK = {'kind': 'candidates', 'channels': [8], 'value_hidden': 16, 'next_boxes': 0,
           'max_candidates': 200, 'd_model': 16, 'heads': 2, 'layers': 1, 'ff': 32}


def _config(**sections):
    data = {'env': {'lookahead': 0}, 'network': dict(NETWORK)}
    for name, values in sections.items():
        data.setdefault(name, {}).update(values)
    return config_from_dict(data)


def _env(**kw) -> StructuredPacking:
    kw.setdefault('candidates', 'grid')
    return StructuredPacking(PackingConfig(stability='stack', orientations='yaw', lookahead=0,
                                           **kw))


def _one(x, y, z, size, orientation=0) -> Candidates:
    c = Candidates.empty(1)
    c.x[0], c.y[0], c.z[0], c.orientation[0] = x, y, z, orientation
    c.size[0] = size
    c.count = 1
    return c


def test_features_of_a_box_in_a_corner_and_on_a_step():
    hm = np.zeros((4, 4), np.int64)
    hm[2:, :] = 2                                    # a step of height 2 at x >= 2
    # A 2x2x1 box in the corner (0, 0) on the floor: walls on -x and -y, the step on +x.
    f = candidate_features(hm, _one(0, 0, 0, (2, 2, 1)), np.array([0]), (4, 4, 4))[0]
    assert f.shape == (FEATURES,)
    np.testing.assert_allclose(f[:10], [0, 0, 0.5, 0.5, 0, 0.25, 0.5, 0.5, 0.25, 0])
    assert f[10] == 1 and f[11] == 0                 # full support, no hole
    np.testing.assert_allclose(f[12:16], [1, 1, 1, 0])   # -x wall, +x step, -y wall, +y open
    np.testing.assert_allclose(f[16:20], [0.75, 0.25, 0.75, -0.25])
    assert f[20] == 0.5 and f[22] == 0               # the step is the highest point
    # Half on the step: rests at z = 2 over a 2-deep hole under its other half.
    f = candidate_features(hm, _one(1, 0, 2, (2, 2, 1)), np.array([0]), (4, 4, 4))[0]
    assert f[10] == 0.5 and f[11] == pytest.approx(1 / 4)   # mean gap 1 cell of H = 4
    assert f[22] > 0                                  # lower neighbours around it


def test_select_slots_keeps_the_lowest_tops_in_the_env_order():
    c = Candidates.empty(5)
    c.z[:] = [3, 0, 2, 0, 1]
    c.size[:] = (1, 1, 1)
    c.count = 5
    mask = np.array([True, True, True, False, True])
    assert select_slots(c, mask, 8).tolist() == [0, 1, 2, 4]
    assert select_slots(c, mask, 2).tolist() == [1, 4]


def test_every_slot_is_its_core_candidate_and_masked_slots_are_refused():
    env = CandidateSetObservation(_env(), 200)
    obs, info = env.reset(options={'sequence': datasets.generate('rs125', seed=5)})
    assert obs['state'].shape == (state_size((10, 10), 200),)
    rng = np.random.default_rng(0)
    for _ in range(10):
        cands, mask = info['candidates'], info['action_mask']
        assert obs['mask'].sum() == mask[:len(cands.x)].sum() > 0
        filled = np.flatnonzero(obs['mask'])
        assert (filled == np.arange(len(filled))).all()  # feasible first, no gaps
        slot = int(rng.choice(filled))
        i = env._index[slot]
        x, y = int(cands.x[i]), int(cands.y[i])
        row = obs['state'][103 + slot * FEATURES:103 + (slot + 1) * FEATURES]
        assert (round(row[0] * 10), round(row[1] * 10)) == (x, y)
        obs, _, done, _, info = env.step(slot)
        assert tuple(env.unwrapped.episode_record()['placements'][-1]['position'][:2]) == (x, y)
        if done:
            break
    empty = int(np.flatnonzero(obs['mask'] == 0)[0])
    with pytest.raises(ValueError, match=f'candidate slot {empty} holds no feasible'):
        env.step(empty)


def test_network_masks_padding_never_samples_it_and_reads_any_grid():
    config = _config()
    net = build_network(config, 2)
    torch.manual_seed(0)
    for grid, k in (((10, 10), 200), ((120, 80), 40)):
        state = torch.rand(70, state_size(grid, k))
        counts = torch.randint(1, 6, (70,))
        mask = torch.arange(k)[None] < counts[:, None]
        logits, value = net(state, mask, grid)
        assert logits.shape == (70, k) and value.shape == (70,)
        assert (logits[~mask] == MASKED_LOGIT).all()
        # Rows in chunks (the update's minibatches) give what one row alone gives.
        alone = net(state[:1], mask[:1], grid)[0]
        torch.testing.assert_close(logits[:1], alone, rtol=1e-4, atol=1e-4)
    state = torch.rand(64, state_size((10, 10), 200))
    mask = torch.zeros(64, 200, dtype=torch.bool)
    mask[:, [0, 1, 2]] = True
    for _ in range(5):
        action, logp, entropy, _ = net.act(state, mask)
        assert set(action.tolist()) <= {0, 1, 2}
    p = torch.softmax(net(state, mask)[0][:, :3], -1)
    torch.testing.assert_close(entropy, -(p * p.log()).sum(-1), rtol=1e-4, atol=1e-5)


def test_config_errors_of_the_candidate_kind():
    assert _config(env={'candidates': 'extreme'}).network.kind == 'candidates'
    with pytest.raises(ConfigError, match='network.kind must be one of map, candidates'):
        config_from_dict({'network': {'kind': 'graph'}})
    with pytest.raises(ConfigError, match='next_boxes must be 0 for network.kind candidates'):
        config_from_dict({'network': {**NETWORK, 'next_boxes': 1}})
    with pytest.raises(ConfigError, match='heads must divide d_model'):
        config_from_dict({'env': {'lookahead': 0}, 'network': {**NETWORK, 'heads': 3}})


def test_checkpoint_round_trip_and_policy_on_other_generators_and_grids(tmp_path):
    config = _config()
    net = build_network(config, 2)
    save_policy(tmp_path / 'p.pt', config, net, {'global_step': 0})
    loaded, loaded_config, meta = load_policy(tmp_path / 'p.pt')
    assert loaded_config == config and meta == {'global_step': 0}
    env = CandidateSetObservation(_env(), 200)
    obs, _ = env.reset(options={'sequence': datasets.generate('rs125', seed=2)})
    state, mask = torch.from_numpy(obs['state'])[None], torch.from_numpy(obs['mask'] > 0)[None]
    with torch.no_grad():
        torch.testing.assert_close(loaded(state, mask), net.eval()(state, mask))
    policy = MapPolicy(str(tmp_path / 'p.pt'), hole_weight=0)
    # Its default hole weight is 0 (the prior lowers a candidate-set actor); given, it is kept.
    assert MapPolicy(str(tmp_path / 'p.pt')).hole_weight == 0.0
    assert MapPolicy(str(tmp_path / 'p.pt'), hole_weight=0.5).hole_weight == 0.5
    # The policy scores each candidate by its slot's logit (it passes the filled slots only).
    raw_obs, raw_info = env.unwrapped._observe(), env.unwrapped._info()
    scores = policy.scores(raw_obs, raw_info)
    with torch.no_grad():
        logits = loaded(state, mask)[0][0].numpy()
    filled = obs['mask'] > 0
    np.testing.assert_allclose(scores[env._index[filled]], logits[filled], rtol=1e-4,
                               atol=1e-4)
    seq = datasets.generate('rs125', seed=11)
    for candidates in ('grid', 'extreme'):
        record = pack_sequence(seq, policy, 'structured', PackingConfig(
            stability='stack', orientations='yaw', candidates=candidates, lookahead=0), seed=0)
        assert len(record['placements']) > 0
    # Another grid: the candidate set reads it (the position map would refuse it).
    raw = _env(container_size=(12, 8, 10))
    obs, info = raw.reset(options={'sequence': datasets.uniform_boxes(
        0, 20, 1, 4, container=(12, 8, 10), name='wide')})
    scores = policy.scores(obs, info)
    feasible = info['action_mask'][:len(scores)]
    assert np.isfinite(scores[feasible]).all() and np.isneginf(scores[~feasible]).all()
    assert feasible[policy.select(obs, info)[0]]


# A tiny training problem: 5 x 5 x 5 containers of uniform boxes.
TINY = dict(env={'grid': [5, 5], 'height': 5, 'train_files': 50},
            network={'max_candidates': 50})


@pytest.fixture
def tiny_sequences(monkeypatch):
    """Training sequences of the tiny problem instead of the config's dataset."""
    from bpp_agent.dqn import train as dqn_train
    monkeypatch.setattr(dqn_train, 'make_sequence_factory', lambda config: lambda index:
                        datasets.uniform_boxes(index, 30, 1, 3, container=(5, 5, 5),
                                               name='tiny'))


def test_tiny_training_run_through_the_ppo_loop_and_resume(tmp_path, tiny_sequences):
    from bpp_agent.ppo import train as ppo_train

    config = _config(**TINY, train={'total_steps': 256, 'num_envs': 4, 'num_steps': 16,
                                    'checkpoint_every_s': 1e9, 'rolling_window': 5})
    result = ppo_train.train(config, tmp_path, progress=False)
    assert result['global_step'] == 256 and result['episodes'] > 0
    policy = MapPolicy(str(tmp_path / 'latest.pt'))
    assert policy.candidate_set
    config.train.total_steps = 320
    again = ppo_train.train(config, tmp_path, resume=True, progress=False)
    assert again['global_step'] == 320 and again['episodes'] > result['episodes']


def test_a_run_can_start_from_another_runs_policy(tmp_path, tiny_sequences):
    import torch
    from bpp_agent.ppo import train as ppo_train
    from bpp_agent.ppo.checkpoint import load_policy

    setting = dict(TINY, train={'total_steps': 64, 'num_envs': 4, 'num_steps': 16,
                                'checkpoint_every_s': 1e9, 'rolling_window': 5})
    ppo_train.train(_config(**setting), tmp_path / 'first', progress=False)
    source = str(tmp_path / 'first' / 'latest.pt')
    # Updates too small to move a weight (a learning rate of 1e-12): the new run's policy is
    # the source's, not the random start of its seed.
    warm = _config(**{**setting, 'train': {**setting['train'], 'init_from': source,
                                           'learning_rate': 1e-12}})
    ppo_train.train(warm, tmp_path / 'warm', progress=False)
    a, _, _ = load_policy(source)
    b, _, _ = load_policy(tmp_path / 'warm' / 'latest.pt')
    pairs = zip(a.state_dict().values(), b.state_dict().values())
    assert all(torch.allclose(x, y, atol=1e-6) for x, y in pairs)
    other = _config(**{**setting, 'network': {'max_candidates': 50, 'd_model': 32},
                       'train': {**setting['train'], 'init_from': source}})
    with pytest.raises(ValueError, match='its network .* is not this config'):
        ppo_train.train(other, tmp_path / 'other', progress=False)
