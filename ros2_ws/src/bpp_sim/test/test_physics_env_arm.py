"""The physics env in arm mode: the simulated UR10 places every box, planned against the
observed stacks, and the mask holds only what the arm can reach."""

import numpy as np
import pytest

pytest.importorskip('bpp_arm.reachability')

from bpp_sim.packing.env import PackingConfig  # noqa: E402
from bpp_sim.packing.sequence import Box, Sequence  # noqa: E402
from bpp_sim.physics.env import ARM_FAILED, PhysicsPacking  # noqa: E402
from bpp_sim.robot_packable import reach_mask  # noqa: E402


def _env(seq, arm=True, **config):
    setting = dict(stability='com', orientations='yaw', candidates='extreme',
                   on_unplaceable='skip')
    setting.update(config)
    return PhysicsPacking(PackingConfig(**setting, extra={'physics': {'arm': arm}})
                          .for_sequence(seq))


def test_the_arm_places_every_box_without_a_contact():
    sizes = [(0.3, 0.2, 0.2), (0.3, 0.25, 0.2), (0.2, 0.2, 0.3), (0.4, 0.3, 0.15),
             (0.25, 0.2, 0.25)]
    seq = Sequence((1.2, 0.8, 0.8), [Box(f'b{i}', s) for i, s in enumerate(sizes)], unit='m')
    env = _env(seq)
    try:
        _, info = env.reset(seed=0, options={'sequence': seq})
        done, checked = False, 0
        while not done:
            # Deepest-bottom-left among the candidates that plan (the agent node's refine).
            ok = np.flatnonzero(info['action_mask'])
            order = ok[np.lexsort((info['candidates'].y[ok], info['candidates'].x[ok],
                                   info['candidates'].z[ok]))]
            action = next(int(a) for a in order if env.check_action(int(a)) is None)
            checked += 1
            _, _, done, _, info = env.step(action)
        rec = env.episode_record()
    finally:
        env.close()
    assert rec['physics']['mode'] == 'arm'
    assert rec['physics']['arm_contacts'] == []
    assert len(rec['placements']) == len(sizes) == checked
    assert not rec['toppled'] and not rec['fallen'] and not rec[ARM_FAILED]
    for box in rec['physics']['boxes']:
        assert box['status'] == 'placed' and box['displacement_m'] < 0.02, box


def test_the_mask_leaves_out_what_the_arm_cannot_reach():
    # Every grid position of a small box in the empty container: the arm reaches the floor
    # low almost everywhere, but not in the corners by the arm (docs/arm.md).
    seq = Sequence((1.2, 0.8, 0.8), [Box('s', (0.15, 0.15, 0.1))], unit='m')
    masks = {}
    for arm in (False, True):
        env = _env(seq, arm=arm, candidates='grid')
        try:
            _, info = env.reset(seed=0, options={'sequence': seq})
            masks[arm] = info['action_mask'].copy()
            if arm:
                cands = info['candidates']
                expected = reach_mask(env.checker, cands, masks[False], env.cell_size, 0.1,
                                      0.01, 'yaw', list(env.observed_m), box_lw=(0.15, 0.15))
        finally:
            env.close()
    assert masks[True].sum() < masks[False].sum()
    assert not (masks[True] & ~masks[False]).any()
    assert np.array_equal(masks[True], expected)


def test_arm_mode_refuses_turning_a_parcel_over():
    seq = Sequence((1.2, 0.8, 0.8), [Box('s', (0.15, 0.15, 0.1))], unit='m')
    with pytest.raises(ValueError, match='about z only'):
        _env(seq, orientations='all')


def test_a_choice_that_does_not_plan_is_filed_as_the_arm_failing():
    seq = Sequence((1.2, 0.8, 0.8), [Box('s', (0.2, 0.2, 0.2)), Box('t', (0.2, 0.2, 0.2))],
                   unit='m')
    env = _env(seq)
    try:
        _, info = env.reset(seed=0, options={'sequence': seq})
        action = int(np.flatnonzero(info['action_mask'])[0])
        key = next(iter(env._plans), None)
        assert key is None
        # Pretend the planner refused it: the cached reason is what step files.
        cand = info['candidates'].at(action)
        env._plans[(0, int(cand['x']), int(cand['y']), int(cand['z']),
                    int(cand['container']), int(cand['orientation']),
                    cand['grasp'])] = 'no plan (test)'
        assert env.check_action(action) == 'no plan (test)'
        _, _, done, _, info = env.step(action)
        assert info['outcome']['status'] == ARM_FAILED and not done
        assert env.cell.on_conveyor == {} and 's' not in env.cell.parcels
        rec_status = env.outcomes[0]['status']
        failures = env.episode_record()['physics']['arm_failures']
    finally:
        env.close()
    assert rec_status == ARM_FAILED
    assert failures == [{'id': 's', 'reason': 'no plan (test)'}]


def test_an_arm_that_stops_holding_its_parcel_files_it_and_the_next_box_is_placed(monkeypatch):
    execution = pytest.importorskip('bpp_arm.execution')
    seq = Sequence((1.2, 0.8, 0.8), [Box('s', (0.3, 0.2, 0.2)), Box('t', (0.3, 0.2, 0.2))],
                   unit='m')
    env = _env(seq)

    class StopsInTheTransfer:
        """Reports a tracking failure once the parcel is in the cup, as the arm node's
        tracker does when the arm lags past its tolerance."""
        def update(self, *args, **kwargs):
            held = env.cell.held is not None
            return execution.TrackerStatus('transfer', 0.5, 0.3 if held else 0.0, None, False,
                                           'tracking error 0.300 rad (test)' if held else '')

    try:
        _, info = env.reset(seed=0, options={'sequence': seq})
        with monkeypatch.context() as patch:
            patch.setattr(execution.ExecutionSettings, 'tracker',
                          lambda self, plan, contact=True, timeout=None, limits=None:
                          StopsInTheTransfer())
            action = int(np.flatnonzero(info['action_mask'])[0])
            _, _, done, _, info = env.step(action)
        assert info['outcome']['status'] == ARM_FAILED and not done
        assert 's' not in env.cell.parcels and env.cell.held is None
        # The arm stopped where the failure caught it; the next plan starts from there.
        action = next(int(a) for a in np.flatnonzero(info['action_mask'])
                      if env.check_action(int(a)) is None)
        _, _, done, _, info = env.step(action)
        assert info['outcome']['status'] == 'placed'
        rec = env.episode_record()
    finally:
        env.close()
    assert rec[ARM_FAILED] == ['s'] and [p['id'] for p in rec['placements']] == ['t']
    assert [s['id'] for s in rec['physics']['arm_stops']] == ['s']
    assert 'tracking error 0.300 rad (test)' in rec['physics']['arm_stops'][0]['reason']
    (failure,) = rec['physics']['arm_failures']
    assert failure['id'] == 's' and 'tracking error 0.300 rad (test)' in failure['reason']
    assert rec['physics']['touchdowns'] == []


def test_the_arm_sets_a_narrow_parcel_against_a_wall_holding_it_off_its_centre():
    # A 0.30 x 0.10 m parcel against the far wall: held at its centre, the wrist would meet
    # the wall (the mask refuses it); held off its centre toward the room, the simulated arm
    # sets it down there with no contact, and it rests where it was planned.
    seq = Sequence((1.2, 0.8, 0.8), [Box('n', (0.30, 0.10, 0.2))], unit='m')
    env = _env(seq, candidates='grid')
    try:
        _, info = env.reset(seed=0, options={'sequence': seq})
        cands = info['candidates']
        wall = np.flatnonzero(info['action_mask'] & (cands.x == 45) & (cands.y == 0)
                              & (cands.orientation == 0))
        assert wall.size == 1
        action = int(wall[0])
        gx, gy = cands.at(action)['grasp']
        assert gx == 0.0 and gy > 0.0   # toward the room, away from the wall at y = 0
        assert env.check_action(action) is None
        _, _, _, _, info = env.step(action)
        rec = env.episode_record()
    finally:
        env.close()
    assert info['outcome']['status'] == 'placed', info['outcome']
    assert rec['physics']['arm_contacts'] == []
    (box,) = rec['physics']['boxes']
    # Where it was planned to the millimetre: a cup put down off its centre by a pick at the
    # centre would leave the parcel 2 cm off.
    assert box['status'] == 'placed' and box['displacement_m'] < 0.005, box
