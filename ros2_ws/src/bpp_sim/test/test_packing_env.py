"""StructuredPacking: geometry against a voxel reference, the obs/info contract, the record."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bpp_sim.packing.candidates import heightmaps_after
from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.sequence import Box, Sequence


def _voxels(record, size, n_containers=1):
    """Voxel occupancy counts rebuilt from a placements record."""
    grid = np.zeros((n_containers, *size), dtype=np.int32)
    for p in record['placements']:
        (x, y, z), (dx, dy, dz) = p['position'], p['size']
        assert min(x, y, z) >= 0
        assert x + dx <= size[0] and y + dy <= size[1] and z + dz <= size[2], p
        grid[p['container'], x:x + dx, y:y + dy, z:z + dz] += 1
    return grid


def _top(grid):
    filled = grid > 0
    idx = np.arange(1, grid.shape[-1] + 1)
    return (filled * idx).max(axis=-1)


def _run(env, seed, pick='random'):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    done = False
    steps = 0
    while not done:
        feasible = np.flatnonzero(info['action_mask'])
        action = int(rng.choice(feasible)) if len(feasible) else 0
        obs, reward, done, truncated, info = env.step(action)
        steps += 1
        assert np.isfinite(reward)
    return obs, info, steps


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000),
       rule=st.sampled_from(['flat', 'com', 'stack', 'support-ratio', 'none']),
       gen=st.sampled_from(['corners', 'grid', 'extreme']),
       orient=st.sampled_from(['none', 'yaw', 'all']))
def test_episode_geometry_matches_voxels(seed, rule, gen, orient):
    cfg = PackingConfig(container_size=(6, 5, 6), stability=rule, candidates=gen,
                        orientations=orient, sequence_length=40)
    env = StructuredPacking(cfg)
    seq = Sequence((6, 5, 6), [Box(f'b{i}', tuple(int(v) for v in s)) for i, s in
                               enumerate(np.random.default_rng(seed).integers(1, 4, (40, 3)))])
    obs, info = env.reset(seed=seed, options={'sequence': seq})
    rng = np.random.default_rng(seed)
    done = False
    while not done:
        feasible = np.flatnonzero(info['action_mask'])
        action = int(rng.choice(feasible)) if len(feasible) else 0
        obs, _, done, _, info = env.step(action)
    record = env.episode_record()
    grid = _voxels(record, (6, 5, 6))
    assert grid.max() <= 1, 'two boxes overlap'
    np.testing.assert_array_equal(_top(grid), env.heightmaps)
    for p in record['placements']:  # nothing floats: something under the footprint
        (x, y, z), (dx, dy, _) = p['position'], p['size']
        assert z == 0 or grid[0, x:x + dx, y:y + dy, z - 1].any()
        if rule == 'flat' and z > 0:
            assert grid[0, x:x + dx, y:y + dy, z - 1].all()
    ids = [p['id'] for p in record['placements']] + record['unplaced']
    assert sorted(ids) == sorted(b.id for b in seq.boxes)
    assert info['terminal_reward'] == pytest.approx(
        sum(np.prod(p['size']) for p in record['placements']) / (6 * 5 * 6))
    assert info['terminal_reward'] == pytest.approx(record['utilization'])


def test_contract_shapes_and_candidates():
    cfg = PackingConfig(lookahead=3, stability='com', candidates='grid')
    env = StructuredPacking(cfg)
    obs, info = env.reset(seed=1)
    assert obs['heightmaps'].shape == (1, 10, 10) and obs['heightmaps'].dtype == np.float32
    assert obs['box'].shape == (3,) and obs['next_boxes'].shape == (3, 3)
    assert env.observation_space.contains(obs)
    mask, cands = info['action_mask'], info['candidates']
    assert mask.shape == (cfg.action_size,) and mask.dtype == bool
    after = heightmaps_after(obs['heightmaps'], cands)
    assert after.shape == (cfg.action_size, 10, 10)
    a = int(np.flatnonzero(mask)[5])
    obs2, *_ = env.step(a)
    np.testing.assert_array_equal(after[a], obs2['heightmaps'][0])


def test_episode_ends_at_first_unplaceable_box():
    boxes = [Box('a', (10, 10, 6)), Box('b', (5, 5, 5)), Box('c', (1, 1, 1))]
    env = StructuredPacking(PackingConfig(stability='flat'))
    obs, info = env.reset(options={'sequence': Sequence((10, 10, 10), boxes)})
    obs, r, done, _, info = env.step(int(np.flatnonzero(info['action_mask'])[0]))
    assert done  # b cannot go anywhere; c is never tried (the literature's protocol)
    rec = env.episode_record()
    assert [p['id'] for p in rec['placements']] == ['a'] and rec['unplaced'] == ['b', 'c']
    assert rec['utilization'] == pytest.approx(0.6)


def test_an_episode_whose_first_box_fits_nowhere_ends_at_its_first_step():
    # 1.19 m fits the 1.2 m container, not with the 2 cm placement margin: nothing is
    # placeable at reset, and the usual loop's first step reports the end.
    seq = Sequence((1.2, 0.8, 0.8), [Box('p0', (1.19, 0.79, 0.3), 5.0),
                                     Box('p1', (0.2, 0.2, 0.2), 1.0)], unit='m')
    env = StructuredPacking(PackingConfig(placement_margin=0.02).for_sequence(seq))
    obs, info = env.reset(options={'sequence': seq})
    assert not info['action_mask'].any()
    obs, reward, done, _, info = env.step(0)
    assert done and reward == 0.0
    rec = env.episode_record()
    assert rec['placements'] == [] and rec['unplaced'] == ['p0', 'p1']
    with pytest.raises(RuntimeError, match='the episode is over; call reset'):
        env.step(0)


def test_sequential_multi_container_opens_next():
    boxes = [Box(f'b{i}', (10, 10, 6)) for i in range(3)]
    env = StructuredPacking(PackingConfig(n_containers=2, multi_container='sequential'))
    obs, info = env.reset(options={'sequence': Sequence((10, 10, 10), boxes)})
    done = False
    while not done:
        obs, _, done, _, info = env.step(int(np.flatnonzero(info['action_mask'])[0]))
    rec = env.episode_record()
    assert [p['container'] for p in rec['placements']] == [0, 1]
    assert rec['unplaced'] == ['b2'] and rec['containers_used'] == 2


def test_metric_sequence_rounds_up_and_reports_metres():
    seq = Sequence((1.2, 0.8, 0.8), [Box('p0', (0.305, 0.2, 0.1), 2.0)], unit='m')
    cfg = PackingConfig().for_sequence(seq)
    assert cfg.container_size == (120, 80, 80)
    env = StructuredPacking(cfg)
    obs, info = env.reset(options={'sequence': seq})
    assert tuple(obs['box']) == (31, 20, 10)  # 0.305 m -> 31 cells, never 30
    env.step(int(np.flatnonzero(info['action_mask'])[0]))
    p = env.episode_record()['placements'][0]
    assert p['size'] == [0.305, 0.2, 0.1] and p['position'] == [0.0, 0.0, 0.0]


def test_placement_margin_grows_the_planned_footprint_not_the_height():
    seq = Sequence((1.2, 0.8, 0.8), [Box('p0', (0.30, 0.2, 0.1), 2.0)], unit='m')
    env = StructuredPacking(PackingConfig(placement_margin=0.02).for_sequence(seq))
    obs, info = env.reset(options={'sequence': seq})
    assert tuple(obs['box']) == (32, 22, 10)  # 2 cm more in length and width only
    with pytest.raises(ValueError, match='placement_margin must be in'):
        PackingConfig(placement_margin=-0.01)
    cells = Sequence((10, 10, 10), [Box('b0', (2, 2, 2))], unit='cells')
    env = StructuredPacking(PackingConfig(placement_margin=0.02))
    with pytest.raises(ValueError, match='needs a metric sequence; this one is in cells'):
        env.reset(options={'sequence': cells})


def test_masked_action_is_a_clear_error():
    env = StructuredPacking(PackingConfig())
    obs, info = env.reset(seed=0)
    bad = int(np.flatnonzero(~info['action_mask'])[0])
    with pytest.raises(ValueError, match='not a feasible candidate'):
        env.step(bad)
