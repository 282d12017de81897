"""PhysicsPacking: the structured env's contract, closed loop, every box accounted for."""

import numpy as np
import pytest

from bpp_sim.packing.env import PackingConfig, StructuredPacking
from bpp_sim.packing.sequence import Box, Sequence
from bpp_sim.physics.env import PhysicsOptions, PhysicsPacking


HALF = (0.12, 0.12)   # half extents (m) of a box filling 3 x 3 cells of 0.08 m


def _sequence() -> Sequence:
    sizes = [(5, 4, 3), (5, 4, 2), (3, 3, 3), (4, 5, 2), (2, 2, 5), (5, 5, 4), (3, 2, 2),
             (4, 4, 4)]
    return Sequence((10, 10, 10), [Box(f'b{i}', s, float(np.prod(s)))
                                   for i, s in enumerate(sizes)])


def _first_feasible(obs: dict, info: dict) -> int:
    return int(np.flatnonzero(info['action_mask'])[0])


def _run(seed: int, config: PackingConfig | None = None) -> tuple[dict, list]:
    env = PhysicsPacking(config or PackingConfig(stability='none'))
    obs, info = env.reset(seed=seed, options={'sequence': _sequence()})
    infos = []
    done = False
    while not done:
        obs, _, done, _, info = env.step(_first_feasible(obs, info))
        infos.append(info)
    record = env.episode_record()
    env.close()
    return record, infos


def test_spaces_match_the_structured_env():
    cfg = PackingConfig(stability='flat')
    phys, struct = PhysicsPacking(cfg), StructuredPacking(cfg)
    assert phys.observation_space == struct.observation_space
    assert phys.action_space == struct.action_space
    obs, info = phys.reset(seed=0, options={'sequence': _sequence()})
    assert phys.observation_space.contains(obs)
    assert info['action_mask'].shape == (phys.n_actions,)
    phys.close()


def test_every_box_is_accounted_for_once_and_the_gap_is_reported():
    record, infos = _run(0)
    ids = [p['id'] for p in record['placements']] + record['unplaced']
    ids += [b['id'] for b in record['fallen'] + record['toppled']]
    assert sorted(ids) == sorted(b.id for b in _sequence().boxes)
    for t in record['fallen'] + record['toppled']:
        assert set(t) == {'id', 'pose'}
    step = infos[0]['physics']
    for key in ('gap_mean_abs', 'gap_max_abs', 'cells_differ', 'status', 'settled'):
        assert key in step
    assert infos[0]['believed_heightmaps'].shape == (1, 10, 10)
    phys = record['physics']
    assert len(phys['boxes']) == len(record['placements']) + len(record['fallen']) + \
        len(record['toppled'])
    for b in phys['boxes']:
        assert len(b['planned']['position']) == 3 and len(b['settled']['quaternion']) == 4
    # Utilization counts only the upright boxes inside.
    volume = sum(np.prod(next(x.size for x in _sequence().boxes if x.id == p['id']))
                 for p in record['placements'])
    assert record['utilization'] == pytest.approx(volume / 1000)


def test_a_fixed_seed_gives_the_same_episode_twice():
    a, _ = _run(5)
    b, _ = _run(5)
    assert a == b


def test_the_observation_is_the_camera_heightmap_after_settling():
    env = PhysicsPacking(PackingConfig(stability='none'))
    obs, info = env.reset(seed=1, options={'sequence': _sequence()})
    assert not obs['heightmaps'].any()
    obs, _, _, _, info = env.step(_first_feasible(obs, info))
    # The first box (5 x 4 x 3 cells) stands in a corner: the camera sees it there.
    hm = obs['heightmaps'][0]
    assert hm.max() == 3 and 18 <= (hm == 3).sum() <= 22
    assert info['physics']['gap_max_abs'] < 1.0
    env.close()


def test_bad_physics_options_are_named():
    with pytest.raises(ValueError, match='camera_height'):
        PhysicsOptions.from_dict({'camera_height': 3.0})
    with pytest.raises(ValueError, match='mount_hieght'):
        PhysicsOptions.from_dict({'camera': {'mount_hieght': 3.0}})
    with pytest.raises(ValueError, match='height_rounding'):
        PhysicsOptions(height_rounding='down')
    with pytest.raises(ValueError, match='corner_push'):
        PhysicsOptions(corner_push=-0.01)
    opts = PhysicsOptions.from_dict({'camera': {'mount_height': 3.0}, 'min_coverage': 0.2})
    assert opts.camera.mount_height == 3.0 and opts.min_coverage == 0.2


def test_the_runner_packs_a_sequence_in_physics():
    # bpp_agent sits above bpp_sim: skip where only bpp_sim is installed.
    pack_sequence = pytest.importorskip('bpp_agent.runner').pack_sequence
    make_policy = pytest.importorskip('bpp_agent.policy').make_policy
    record = pack_sequence(_sequence(), make_policy('first-fit'), 'physics',
                           PackingConfig(stability='flat'), seed=0)
    assert record['policy'] == 'first-fit' and record['physics']['env'] == 'physics'
    assert 0 < record['utilization'] <= 1


def test_the_release_slides_against_the_side_the_plan_touches():
    env = PhysicsPacking(PackingConfig(stability='none'))
    env.reset(seed=0, options={'sequence': _sequence()})
    push = env.physics.corner_push
    env.observed_m[0] = 0.0
    # Against the -x and -y walls: leaned into the corner, as before.
    assert env._leaning_error(0, 0, 0, 3, 3, 0.0, HALF).bias == (-push, -push)
    # Pushed into a face, the box squares against it: no yaw error then.
    assert env._leaning_error(0, 0, 0, 3, 3, 0.0, HALF).yaw_sigma == 0.0
    # Open floor all round: released as planned, with the error model's yaw.
    assert env._leaning_error(0, 3, 3, 3, 3, 0.0, HALF).bias == (0.0, 0.0)
    yaw = env.physics.placement_error.yaw_sigma
    assert yaw > 0 and env._leaning_error(0, 3, 3, 3, 3, 0.0, HALF).yaw_sigma == yaw
    # Touching only the +x wall and a +y neighbour: slides toward them.
    env.observed_m[0, 7:10, 8] = 0.3
    assert env._leaning_error(0, 7, 5, 3, 3, 0.0, HALF).bias == (push, push)
    # A neighbour on -x wins over the +x wall.
    env.observed_m[0, 6, 5:8] = 0.3
    assert env._leaning_error(0, 7, 5, 3, 3, 0.0, HALF).bias[0] == -push
    off = PhysicsPacking(PackingConfig(stability='none'),
                         physics=PhysicsOptions(slide_any_side=False))
    off.reset(seed=0, options={'sequence': _sequence()})
    off.observed_m[0] = 0.0
    assert off._leaning_error(0, 7, 3, 3, 3, 0.0, HALF).bias == (0.0, 0.0)
    env.close()
    off.close()


def test_the_cleared_release_keeps_the_clearance_from_the_walls_as_the_agent_node_does():
    env = PhysicsPacking(PackingConfig(stability='none'),
                         physics=PhysicsOptions(release_clearance=0.004))
    env.reset(seed=0, options={'sequence': _sequence()})
    env.observed_m[0] = 0.0
    # A box filling its cells in the corner: the 1 cm lean into the walls is moved to stand
    # the clearance off them (the agent node's release_offset); the yaw error stays.
    model = env._leaning_error(0, 0, 0, 3, 3, 0.0, HALF)
    assert model.bias == pytest.approx((0.004, 0.004))
    assert model.yaw_sigma == env.physics.placement_error.yaw_sigma
    # Open floor all round: as planned.
    assert env._leaning_error(0, 3, 3, 3, 3, 0.0, HALF).bias == (0.0, 0.0)
    env.close()


def test_the_physics_env_uses_the_level_tolerance_of_metric_sequences():
    seq = Sequence((0.4, 0.3, 0.3), [Box('a', (0.2, 0.3, 0.1)), Box('b', (0.2, 0.3, 0.09)),
                                     Box('c', (0.4, 0.3, 0.05))], unit='m')
    for tol, cells in ((0.0, 0), (0.01, 1), (0.025, 2)):
        env = PhysicsPacking(PackingConfig(stability='flat', level_tolerance=tol)
                             .for_sequence(seq))
        env.reset(seed=0, options={'sequence': seq})
        assert env.tolerance == cells and env.structures[0].tolerance == cells
        env.close()
    with pytest.raises(ValueError, match='level_tolerance'):
        PackingConfig(level_tolerance=-0.01)
