"""The simulated cell's logic without a ROS graph: accounting, the decision image, container
changes."""

import logging
import math

import numpy as np
import pytest

from bpp_sim.cell_runtime import CellRuntime, CellRuntimeParams, Plan
from bpp_sim.sim_time import TimeMode


class Outputs:
    """Records what the runtime publishes."""

    def __init__(self) -> None:
        self.outcomes, self.counts = [], {}

    def _count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    def clock(self) -> None:
        self._count('clock')

    def joints(self) -> None:
        self._count('joints')

    def parcels(self) -> None:
        self._count('parcels')

    def state(self) -> None:
        self._count('state')

    def outcome(self, outcome) -> None:
        self.outcomes.append(outcome)

    def decision_images_gone(self) -> None:
        self._count('images_gone')

    def hold(self, wall: float) -> None:
        pass


@pytest.fixture()
def runtime():
    out = Outputs()
    rt = CellRuntime(CellRuntimeParams(time_mode=TimeMode.parse('sync')), out,
                     logging.getLogger('cell'))
    yield rt, out
    rt.close()


def _run_until(rt: CellRuntime, condition, sim_limit: float = 30.0) -> None:
    """Tick until condition() holds (the world stands still when it waits for the graph)."""
    end = rt.sim_time + sim_limit
    while not condition():
        before = rt.sim_time
        rt.tick()
        assert rt.sim_time < end, f'not reached by t={rt.sim_time:.2f} s (waits: {rt.waiting})'
        if rt.sim_time == before and rt.waiting == 'graph' and not condition():
            raise AssertionError('the world waits for the graph and the condition never holds')


def test_every_box_gets_one_outcome_and_reset_clears(runtime):
    rt, out = runtime
    assert rt.spawn('nan', (0.2, math.nan, 0.2), 0.0)[0] == 'invalid'
    assert rt.spawn('a', (0.3, 0.2, 0.2), 0.0) == ('accepted', '')
    assert rt.spawn('a', (0.3, 0.2, 0.2), 0.0) == ('accepted', '')   # a repeated request
    status, reason = rt.spawn('b', (0.3, 0.2, 0.2), 0.0)
    assert status == 'busy' and 'a waits' in reason               # no outcome: asked again
    rt.rejected('a', 'rejected_no_fit', 'no fit')
    rt.rejected('a', 'rejected_no_fit', 'no fit')                 # once only
    assert [(o.box_id, o.status) for o in out.outcomes] == [
        ('nan', 'rejected_invalid'), ('a', 'rejected_no_fit')]
    assert rt.arrived == 2 and rt.station_box is None and 'a' not in rt.cell.parcels
    assert rt.spawn('b', (0.3, 0.2, 0.2), 0.0)[0] == 'accepted'
    assert 'b' in rt.reset()                                       # cleared without an outcome
    assert rt.arrived == 0 and not any(rt.counts.values()) and rt.station_box is None


def test_the_decision_image_comes_once_the_parcel_waits_at_the_station(runtime):
    rt, _ = runtime
    rt.spawn('a', (0.3, 0.2, 0.2), 0.0)
    _run_until(rt, lambda: rt.decision_for == 'a')
    arrived = rt.sim_time
    assert rt.cell.at_pick_station() == 'a' and rt.station_pose is not None
    # Sync: nothing moves, the world waits for the decision.
    for _ in range(5):
        rt.tick()
    assert rt.waiting == 'graph' and rt.sim_time == arrived
    # The image comes back from the render process stamped with that instant, one per camera.
    import time

    deadline = time.monotonic() + 60.0
    done = None
    while done is None and time.monotonic() < deadline:
        done = rt.poll_images()
        time.sleep(0.01)
    assert done is not None, 'no image from the render process in 60 s'
    stamp, images, decision = done
    assert stamp == arrived and decision and len(images) == 1
    assert images[0].shape == (240, 320)


def _released_in_container_0(rt: CellRuntime, box_id: str) -> np.ndarray:
    """A box let go where the agent planned it in container 0, as the arm would (the arm is
    not driven here)."""
    from bpp_sim.physics.parcels import ParcelSpec

    centre = np.array([0.15, 0.10, 0.10])
    rt.known.add(box_id)
    rt.arrived += 1
    rt.planned_placement(box_id, Plan(0, centre, np.array([0.0, 0.0, 0.0, 1.0])), rt.sim_time)
    rt.cell.place_direct(ParcelSpec.from_size(box_id, (0.3, 0.2, 0.2), None), 0, centre, 0.0,
                         np.random.default_rng(0))
    rt.settling[box_id] = rt.sim_time
    return centre


def test_a_released_box_settles_into_its_planned_container_and_is_placed(runtime):
    rt, out = runtime
    _released_in_container_0(rt, 'a')
    _run_until(rt, lambda: bool(out.outcomes))
    assert out.outcomes[0].status == 'placed' and out.outcomes[0].container == 0
    state = rt.container_states()[0]
    assert state['boxes_placed'] == 1
    assert state['utilization'] == pytest.approx(0.3 * 0.2 * 0.2 / (1.2 * 0.8 * 0.8), rel=1e-6)


def test_a_container_change_takes_its_parcels_and_is_refused_while_unsafe(runtime, monkeypatch):
    rt, out = runtime
    centre = _released_in_container_0(rt, 'a')
    ok, why, _ = rt.change_container(0)
    assert not ok and 'a still settle' in why
    assert not rt.change_container(1)[0]                     # no such slot
    _run_until(rt, lambda: bool(out.outcomes))
    # The arm holds the next parcel for this container: refused.
    rt.planned['b'] = Plan(0, centre, np.array([0.0, 0.0, 0.0, 1.0]))
    monkeypatch.setattr(type(rt.cell), 'held', property(lambda cell: 'b'))
    ok, why, _ = rt.change_container(0)
    assert not ok and 'holds b' in why
    monkeypatch.undo()
    ok, message, change = rt.change_container(0)
    assert ok, message
    assert change['closed_id'] == 0 and change['new_id'] == 1 and change['boxes'] == 1
    assert change['utilization'] == pytest.approx(0.3 * 0.2 * 0.2 / (1.2 * 0.8 * 0.8), rel=1e-6)
    assert change['ready_at'] == pytest.approx(rt.sim_time + rt.params.change_duration)
    assert 'a' not in rt.cell.parcels and rt.slot_ids == [1] and rt.closed == [change]
    assert rt.container_states()[0] == {'slot': 0, 'container': 1, 'boxes_placed': 0,
                                        'utilization': 0.0}
    ok, why, _ = rt.change_container(0)
    assert not ok and 'change runs until' in why
    # Its outcome stays: the parcel was placed, then left with its container.
    assert [o.status for o in out.outcomes] == ['placed']


@pytest.mark.parametrize('mode', ['sync', 'max', '1.0'])
def test_the_world_keeps_in_lockstep_with_a_running_goal_in_every_time_mode(mode):
    out = Outputs()
    rt = CellRuntime(CellRuntimeParams(time_mode=TimeMode.parse(mode)), out,
                     logging.getLogger('cell'))
    try:
        rt.tracker.lockstep = True           # the arm node acknowledges what it acts on
        rt.arm_goal_running = True
        rt.last_joint_stamp, rt.acked = rt.sim_time, rt.sim_time - 0.01
        assert rt.wait_reason() == 'lockstep'
        before = rt.sim_time
        rt.tick()
        assert rt.sim_time == before          # not one step before the acknowledgement
        rt.acknowledged(rt.last_joint_stamp, 'a', goal_ended=False, goal_succeeded=False)
        assert rt.wait_reason() != 'lockstep'
    finally:
        rt.close()
