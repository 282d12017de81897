"""The position-map PPO agent: the map layout against the core's candidates, masking, GAE,
config errors, checkpoints, and the policy packing through the runner."""

import numpy as np
import pytest
import torch

from bpp_sim.packing import datasets
from bpp_sim.packing.env import PackingConfig, StructuredPacking

from bpp_agent.dqn.config import ConfigError
from bpp_agent.ppo.checkpoint import build_network, load_policy, save_policy
from bpp_agent.ppo.config import PPOConfig, config_from_dict, load_config, save_config
from bpp_agent.ppo.network import MASKED_LOGIT
from bpp_agent.ppo.observation import PositionMapObservation, map_index, state_channels
from bpp_agent.ppo.policy import HOLE_WEIGHT, MapPolicy
from bpp_agent.ppo.train import gae
from bpp_agent.runner import pack_sequence


def _env(**kw) -> StructuredPacking:
    return StructuredPacking(PackingConfig(stability='stack', orientations='yaw',
                                           candidates='grid', lookahead=1, **kw))


def test_every_feasible_map_cell_places_the_box_there():
    env = PositionMapObservation(_env(), n_next=1)
    obs, info = env.reset(options={'sequence': datasets.generate('rs125', seed=5)})
    rng = np.random.default_rng(0)
    for _ in range(12):
        cands, mask = info['candidates'], info['action_mask']
        # The map's feasible cells are exactly the feasible candidates.
        assert obs['mask'].sum() == mask[:len(cands.x)].sum() > 0
        cell = int(rng.choice(np.flatnonzero(obs['mask'])))
        o, rest = divmod(cell, 100)
        x, y = divmod(rest, 10)
        i = int(map_index(cands, mask, (10, 10), 2)[cell])
        assert (cands.orientation[i], cands.x[i], cands.y[i]) == (o, x, y)
        box_before = obs['state'][1:4, 0, 0] * 10
        obs, _, done, _, info = env.step(cell)
        placed = env.unwrapped.episode_record()['placements'][-1]
        assert tuple(placed['position'][:2]) == (x, y)
        assert sorted(box_before.round().astype(int)) == sorted(placed['size'])
        if done:
            break


def test_infeasible_map_cell_is_refused_with_its_number():
    env = PositionMapObservation(_env())
    obs, _ = env.reset(options={'sequence': datasets.generate('rs125', seed=5)})
    cell = int(np.flatnonzero(obs['mask'] == 0)[0])
    with pytest.raises(ValueError, match=f'map cell {cell} is not a feasible placement'):
        env.step(cell)


def test_map_observation_needs_grid_candidates():
    env = StructuredPacking(PackingConfig(candidates='corners'))
    with pytest.raises(ValueError, match='needs candidates=grid'):
        PositionMapObservation(env)


def test_state_channels_are_heightmap_then_box_planes():
    hm = np.arange(6).reshape(2, 3)
    state = state_channels(hm, np.array([1, 2, 3]), np.array([[2, 2, 2]]), (2, 3, 6), 1)
    assert state.shape == (7, 2, 3)
    assert np.allclose(state[0], hm / 6)
    assert np.allclose(state[1:4, 1, 2], [1 / 2, 2 / 3, 3 / 6])
    assert np.allclose(state[4:7, 0, 0], [1, 2 / 3, 2 / 6])


def test_masked_cells_are_never_sampled_and_entropy_counts_only_feasible_ones():
    config = PPOConfig()
    net = build_network(config, 2)
    torch.manual_seed(0)
    state = torch.rand(64, 7, 10, 10)
    mask = torch.zeros(64, 200, dtype=torch.bool)
    mask[:, [3, 50, 199]] = True
    action, logp, entropy, value = net.act(state, mask)
    assert set(action.tolist()) <= {3, 50, 199}
    assert value.shape == (64,) and logp.shape == (64,)
    logits, _ = net(state, mask)
    assert (logits[~mask] == MASKED_LOGIT).all()
    p = torch.softmax(logits[:, [3, 50, 199]], -1)
    assert torch.allclose(entropy, -(p * p.log()).sum(-1), atol=1e-5)


def test_gae_stops_at_episode_ends():
    rewards = np.array([[1.0], [2.0], [3.0]], np.float32)
    values = np.array([[0.5], [0.25], [1.0]], np.float32)
    dones = np.array([[0.0], [1.0], [0.0]], np.float32)
    adv, ret = gae(rewards, values, dones, np.array([4.0], np.float32), 1.0, 0.5)
    # t=2 bootstraps from next_value; t=1 ends its episode; t=0 sees t=1 only.
    d2 = 3 + 4 - 1.0
    d1 = 2 - 0.25
    d0 = 1 + 0.25 - 0.5
    assert np.allclose(adv[:, 0], [d0 + 0.5 * d1, d1, d2])
    assert np.allclose(ret, adv + values)


def test_config_round_trip_and_errors(tmp_path):
    config = config_from_dict({'algorithm': 'ppo', 'network': {'channels': [8, 8]},
                               'train': {'num_envs': 4, 'num_steps': 8}})
    assert config.env.candidates == 'grid' and config.network.channels == (8, 8)
    save_config(config, tmp_path / 'c.yaml')
    assert load_config(tmp_path / 'c.yaml') == config
    with pytest.raises(ConfigError, match='env.candidates must be grid'):
        config_from_dict({'env': {'candidates': 'corners'}})
    with pytest.raises(ConfigError, match='unknown key train.epsilon'):
        config_from_dict({'train': {'epsilon': 0.1}})
    with pytest.raises(ConfigError, match='num_minibatches must divide'):
        config_from_dict({'train': {'num_envs': 3, 'num_steps': 5, 'num_minibatches': 4}})
    with pytest.raises(ConfigError, match='not a ppo config'):
        config_from_dict({'algorithm': 'dqn'})


def test_policy_packs_through_the_runner_and_over_other_candidates(tmp_path):
    config = config_from_dict({'network': {'channels': [8]}})
    net = build_network(config, 2)
    save_policy(tmp_path / 'p.pt', config, net, {'global_step': 0})
    loaded, loaded_config, meta = load_policy(tmp_path / 'p.pt')
    assert loaded_config == config and meta == {'global_step': 0}
    policy = MapPolicy(str(tmp_path / 'p.pt'))
    seq = datasets.generate('rs125', seed=11)
    for candidates in ('grid', 'corners'):
        record = pack_sequence(seq, policy, 'structured', PackingConfig(
            stability='stack', orientations='yaw', candidates=candidates, lookahead=1), seed=0)
        assert len(record['placements']) > 0
        assert len(record['placements']) + len(record['unplaced']) == len(seq.boxes)


def test_hole_weight_charges_each_candidate_its_hole_volume(tmp_path):
    from bpp_sim.packing.reward import hole_volumes

    config = config_from_dict({'network': {'channels': [8]}})
    save_policy(tmp_path / 'p.pt', config, build_network(config, 2))
    env = _env()
    obs, info = env.reset(options={'sequence': datasets.generate('rs125', seed=4)})
    for _ in range(6):  # an uneven surface, so candidates differ in their holes
        obs, _, _, _, info = env.step(int(np.flatnonzero(info['action_mask'])[-1]))
    bare = MapPolicy(str(tmp_path / 'p.pt'), hole_weight=0).scores(obs, info)
    charged = MapPolicy(str(tmp_path / 'p.pt'), hole_weight=2.0).scores(obs, info)
    c, i = info['candidates'], np.flatnonzero(info['action_mask'])
    holes = hole_volumes(obs['heightmaps'][0], c.x[i], c.y[i], c.z[i], c.size[i, 0],
                         c.size[i, 1])
    assert holes.max() > 0
    np.testing.assert_allclose(charged[i], bare[i] - 2.0 * holes, rtol=1e-5, atol=1e-4)
    assert np.isneginf(charged[~info['action_mask'][:len(c.x)]]).all()
    with pytest.raises(ValueError, match='hole_weight must be >= 0'):
        MapPolicy(str(tmp_path / 'p.pt'), hole_weight=-1)
    assert MapPolicy(str(tmp_path / 'p.pt')).hole_weight == HOLE_WEIGHT  # a position map's


def test_policy_refuses_another_grid(tmp_path):
    config = config_from_dict({'network': {'channels': [8]}})
    save_policy(tmp_path / 'p.pt', config, build_network(config, 2))
    env = StructuredPacking(PackingConfig(container_size=(12, 8, 10), candidates='grid'))
    obs, info = env.reset(options={'sequence': datasets.uniform_boxes(
        0, 20, 1, 4, container=(12, 8, 10), name='wide')})
    with pytest.raises(ValueError, match='reads a 10x10 heightmap, this container is 12x8'):
        MapPolicy(str(tmp_path / 'p.pt')).select(obs, info)


def _tiny_sequence(seed: int):
    return datasets.uniform_boxes(seed, 40, 1, 3, container=(5, 5, 5), name='tiny')


def _mean_utilization(policy, seeds) -> float:
    config = PackingConfig(container_size=(5, 5, 5), stability='stack', orientations='yaw',
                           candidates='grid', lookahead=1)
    return float(np.mean([pack_sequence(_tiny_sequence(s), policy, 'structured', config,
                                        seed=s)['utilization'] for s in seeds]))


def test_short_training_run_beats_random_and_resumes(tmp_path, monkeypatch):
    from bpp_agent.dqn import train as dqn_train
    from bpp_agent.policy import make_policy
    from bpp_agent.ppo import train as ppo_train

    monkeypatch.setattr(dqn_train, 'make_sequence_factory',
                        lambda config: lambda index: _tiny_sequence(index))
    config = config_from_dict({
        'env': {'grid': [5, 5], 'height': 5, 'train_files': 500},
        'network': {'channels': [16, 16], 'value_hidden': 32},
        'train': {'total_steps': 12_000, 'num_envs': 8, 'num_steps': 32,
                  'learning_rate': 1e-3, 'checkpoint_every_s': 1e9, 'seed': 3,
                  'rolling_window': 50},
    })
    result = ppo_train.train(config, tmp_path, progress=False)
    assert result['global_step'] >= 12_000
    seeds = range(50_000, 50_040)  # never used in training (files 0..499)
    ppo = _mean_utilization(MapPolicy(str(tmp_path / 'latest.pt')), seeds)
    rand = _mean_utilization(make_policy('random', seed=0), seeds)
    assert ppo > rand + 0.03, (ppo, rand)
    # Resume carries on from the saved step count.
    config.train.total_steps = 12_800
    again = ppo_train.train(config, tmp_path, resume=True, progress=False)
    assert again['global_step'] >= 12_800 and again['episodes'] > result['episodes']


def test_greedy_curve_evaluates_each_snapshot_once(tmp_path, monkeypatch):
    from bpp_agent import learning_curve

    config = config_from_dict({'network': {'channels': [8]}})
    net = build_network(config, 2)
    (tmp_path / 'snapshots').mkdir()
    for step in (100, 50):
        save_policy(tmp_path / 'snapshots' / f'step_{step:09d}.pt', config, net,
                    {'global_step': step, 'wall_s': step / 10})
    rows = learning_curve.greedy_curve(tmp_path, sequences=2)
    assert [r['global_step'] for r in rows] == [50, 100]
    assert all(0 < r['utilization'] <= 1 and r['wall_s'] == r['global_step'] / 10
               for r in rows)
    # Identical weights pack identically.
    assert rows[0]['utilization'] == rows[1]['utilization']

    def fail(*_args):
        raise AssertionError('a cached snapshot was evaluated again')
    monkeypatch.setattr(learning_curve, 'greedy_utilization', fail)
    assert learning_curve.greedy_curve(tmp_path, sequences=2) == rows
    monkeypatch.undo()
    bare = learning_curve.greedy_curve(tmp_path, sequences=2, hole_weight=0)
    assert {r['variant'] for r in bare} == {'hole_weight=0'}
    assert {r['variant'] for r in rows} == {'hole_weight=0.5'}
    # A cache from before the variant column holds bare-policy rows: read as hole_weight=0.
    cache = tmp_path / 'greedy.csv'
    lines = cache.read_text().splitlines()
    old = [','.join(f for i, f in enumerate(line.split(',')) if i != 1) for line in lines
           if 'hole_weight=0.5' not in line]
    cache.write_text('\n'.join(old) + '\n')
    monkeypatch.setattr(learning_curve, 'greedy_utilization', fail)
    assert learning_curve.greedy_curve(tmp_path, sequences=2, hole_weight=0) == bare
    monkeypatch.undo()
    with pytest.raises(ValueError, match="overlap the checkpoint's training seeds"):
        learning_curve.greedy_utilization(tmp_path / 'snapshots' / 'step_000000050.pt',
                                          range(0, 2))
    with pytest.raises(FileNotFoundError, match='holds no policy snapshots'):
        learning_curve.greedy_curve(tmp_path / 'nothing')


def test_decision_bench_times_every_learnt_policy(capsys):
    from bpp_agent.dqn.bench import bench

    results = bench(quick=True)
    assert set(results) == {'10x10', '10x10 ppo', '10x10 ppo-cand', '120x80',
                            '120x80 ppo-cand'}
    for row in results.values():
        assert row['decisions'] > 0 and row['median_ms'] > 0 and row['env_median_ms'] > 0
    printed = capsys.readouterr().out
    assert '10x10 ppo' in printed and '120x80 ppo-cand' in printed


def test_every_committed_config_loads():
    from pathlib import Path

    from bpp_agent.dqn.config import load_config as load_dqn, read_yaml

    folder = Path(__file__).resolve().parents[1] / 'config'
    files = sorted(folder.glob('*.yaml'))
    assert len(files) >= 10
    kinds = set()
    for path in files:
        kind = 'ppo' if read_yaml(path).get('algorithm') == 'ppo' else 'dqn'
        (load_config if kind == 'ppo' else load_dqn)(path)
        kinds.add(kind)
    assert kinds == {'dqn', 'ppo'}


def test_bpp_train_runs_a_ppo_config_and_eval_and_plot_read_it(tmp_path):
    import json

    import yaml

    from bpp_agent.cli.main import main

    cfg = tmp_path / 'tiny.yaml'
    cfg.write_text('algorithm: ppo\nnetwork:\n  channels: [8]\n  value_hidden: 16\n'
                   'train:\n  num_envs: 2\n  num_steps: 8\n  num_minibatches: 2\n')
    run = tmp_path / 'run'
    assert main(['train', '--config', str(cfg), '--out', str(run), '--seed', '7',
                 '--steps', '160', '--no-progress']) == 0
    written = yaml.safe_load((run / 'config.yaml').read_text())
    assert written['algorithm'] == 'ppo' and written['train']['seed'] == 7
    assert (run / 'latest.pt').is_file() and list((run / 'snapshots').glob('*.pt'))
    out = tmp_path / 'eval'
    assert main(['eval', '--policy', 'ppo', 'dbl', '--ppo-checkpoint', str(run / 'latest.pt'),
                 '--sequences', '2', '--candidates', 'grid', '--out', str(out)]) == 0
    results = json.loads((out / 'eval.json').read_text())['results']['rs125']
    assert results['ppo']['sequences'] == 2 and results['dbl']['sequences'] == 2
    bare = tmp_path / 'bare'  # the bare actor is reported under its own name beside it
    assert main(['eval', '--policy', 'ppo', '--ppo-checkpoint', str(run / 'latest.pt'),
                 '--ppo-hole-weight', '0', '--sequences', '2', '--candidates', 'grid',
                 '--include', str(out), '--out', str(bare)]) == 0
    merged = json.loads((bare / 'eval.json').read_text())
    assert {'ppo', 'ppo (hole 0)', 'dbl'} <= set(merged['results']['rs125'])
    assert '--ppo-hole-weight 0' in merged['command']
    assert main(['plot', str(run), '--greedy', '2', '--ppo-hole-weight', '0', '0.5',
                 '--out', str(tmp_path / 'c.png')]) == 0
    assert (tmp_path / 'c.png').is_file()
    cached = (run / 'greedy.csv').read_text()
    assert 'hole_weight=0,' in cached and 'hole_weight=0.5,' in cached


def test_each_shipped_ppo_checkpoint_is_what_it_is_listed_as():
    from bpp_agent.dqn.checkpoint import find_shipped
    from bpp_agent.ppo.checkpoint import SHIPPED_BY_GRID, SHIPPED_DATASETS, default_checkpoint

    grids = {name: grid for grid, name in SHIPPED_BY_GRID.items()}
    for grid, name in SHIPPED_BY_GRID.items():
        assert default_checkpoint(grid).name == name
    for name, dataset in SHIPPED_DATASETS.items():
        _, config, meta = load_policy(find_shipped(name))
        assert config.env.dataset == dataset
        assert tuple(config.env.grid) == grids.get(name, (10, 10))
        assert config.env.lookahead == 0 and config.network.next_boxes == 0  # BPP-1
        assert meta['global_step'] > 0
