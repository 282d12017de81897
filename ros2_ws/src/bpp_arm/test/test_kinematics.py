"""UR10 / UR10e kinematics: FK against PyBullet's FK of the URDF, IK round trips, limits."""

import math

from hypothesis import example, given, settings, strategies as st
import numpy as np
import pytest

from bpp_arm.kinematics import (
    forward, HOME, inverse_all, inverse_nearest, JOINT_NAMES, nearest_within_limits, pose_error,
    robot_params, T_BASE_LINK_BASE, tool_down_pose, UR10, UR10E,
)

joint_vectors = st.lists(st.floats(-math.pi, math.pi, allow_nan=False), min_size=6, max_size=6)


@pytest.fixture(scope='module')
def bullet():
    pb = pytest.importorskip('pybullet')
    from bpp_arm.urdf import ur10_urdf_path
    client = pb.connect(pb.DIRECT)
    robots = {}
    for variant in ('ur10', 'ur10e'):
        body = pb.loadURDF(ur10_urdf_path(variant), useFixedBase=True, physicsClientId=client)
        info = [pb.getJointInfo(body, j, physicsClientId=client)
                for j in range(pb.getNumJoints(body, physicsClientId=client))]
        joints = {i[1].decode(): i[0] for i in info}
        links = {i[12].decode(): i[0] for i in info}
        robots[variant] = (body, joints, links)
    yield pb, client, robots
    pb.disconnect(client)


def _link_pose(pb, client, body, link):
    state = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    t = np.eye(4)
    t[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(state[5]), (3, 3))
    t[:3, 3] = state[4]
    return t


@pytest.mark.parametrize('variant', ['ur10', 'ur10e'])
def test_fk_matches_pybullet_urdf(bullet, variant):
    pb, client, robots = bullet
    body, joints, links = robots[variant]
    rng = np.random.default_rng(7)
    for q in rng.uniform(-math.pi, math.pi, size=(50, 6)):
        for name, value in zip(JOINT_NAMES, q):
            pb.resetJointState(body, joints[name], value, physicsClientId=client)
        base = _link_pose(pb, client, body, links['base'])
        base_link = _link_pose(pb, client, body, links['base_link'])
        tool0 = _link_pose(pb, client, body, links['tool0'])
        dp, dr = pose_error(np.linalg.inv(base) @ tool0, forward(q, variant))
        assert dp < 1e-3 and dr < math.radians(0.1), (q, dp, dr)
        # base_link <- base is pi about z.
        dp, dr = pose_error(np.linalg.inv(base_link) @ base, T_BASE_LINK_BASE)
        assert dp < 1e-9 and dr < 1e-6


def test_fk_zero_pose_reads_as_in_anchors():
    # anchors.md: tool0 at (-1.1843, -0.2561, 0.0116) m in base at all-zero joints.
    np.testing.assert_allclose(forward(np.zeros(6))[:3, 3], [-1.1843, -0.2561, 0.0116],
                               atol=1e-4)


def test_fk_is_vectorised():
    q = np.random.default_rng(0).uniform(-3, 3, size=(4, 3, 6))
    batch = forward(q)
    assert batch.shape == (4, 3, 4, 4)
    np.testing.assert_allclose(batch[2, 1], forward(q[2, 1]))


@settings(max_examples=150, deadline=None)
@given(joint_vectors, st.sampled_from(['ur10', 'ur10e']))
@example([0.0, 0.0, 0.0, -1.0, 0.0, 0.0], 'ur10e')  # stretched elbow and singular wrist
@example([0.0] * 6, 'ur10')
@example([0.0, 2.5, 0.0, -1.0, 8.416228606334151e-09, 0.0], 'ur10')  # stretched, nearly singular
def test_ik_round_trip_contains_the_configuration(q, variant):
    q = np.array(q)
    pose = forward(q, variant)
    sols = inverse_all(pose, variant, wrist_3_default=q[5])
    assert 1 <= len(sols) <= 8
    for s in sols:
        dp, dr = pose_error(forward(s, variant), pose)
        assert dp < 1e-6 and dr < 1e-6
    # Away from the wrist singularity (wrist 2 at 0 or pi couples wrists 1 and 3) the original
    # configuration is among them, up to whole turns.
    if abs(math.sin(q[4])) < 1e-3:
        return
    diff = np.abs(np.angle(np.exp(1j * (sols - q))))
    assert diff.max(axis=1).min() < 1e-5


def test_generic_pose_has_eight_solutions():
    pose = tool_down_pose(np.array([0.6, 0.3, 0.2]), yaw=0.4)
    sols = inverse_all(pose)
    assert len(sols) == 8
    assert len({tuple(np.round(s, 6)) for s in sols}) == 8


def test_unreachable_pose_has_no_solution():
    assert len(inverse_all(tool_down_pose(np.array([2.0, 0.0, 0.3]), 0.0))) == 0
    assert inverse_nearest(tool_down_pose(np.array([0.0, 0.0, 2.0]), 0.0), HOME) is None


def test_nearest_solution_is_near_reference_and_within_limits():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(UR10.lower() * 0.9, UR10.upper() * 0.9)
        q[2] = rng.uniform(-3.0, 3.0)
        found = inverse_nearest(forward(q), q)
        np.testing.assert_allclose(found, q, atol=1e-6)
        assert np.all(found >= UR10.lower()) and np.all(found <= UR10.upper())


def test_nearest_rejects_solutions_outside_limits():
    narrow = robot_params('ur10')
    from dataclasses import replace
    tight = replace(narrow, position_lower=(-0.1,) * 6, position_upper=(0.1,) * 6)
    sols = np.array([[0.0, 0.0, 0.0, 0.0, 0.5, 0.0]])
    assert nearest_within_limits(sols, np.zeros(6), tight) is None
    # Whole turns bring a solution into range: 2 pi + 0.05 -> 0.05.
    sols = np.array([[2 * math.pi + 0.05, 0, 0, 0, 0, 0]])
    np.testing.assert_allclose(nearest_within_limits(sols, np.zeros(6), tight)[0], 0.05)


def test_tool_down_pose_points_down_with_yaw():
    t = tool_down_pose(np.array([0.5, 0.1, 0.3]), yaw=math.pi / 2)
    np.testing.assert_allclose(t[:3, 2], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(t[:3, 0], [0, 1, 0], atol=1e-12)
    assert abs(np.linalg.det(t[:3, :3]) - 1.0) < 1e-12


def test_bad_input_is_named():
    with pytest.raises(ValueError, match='unknown robot variant'):
        robot_params('ur5')
    with pytest.raises(ValueError, match='6 entries'):
        forward(np.zeros(5))
    with pytest.raises(ValueError, match='4x4'):
        inverse_all(np.eye(3))


def test_ur10e_differs_from_ur10():
    assert UR10E.d1 != UR10.d1
    assert not np.allclose(forward(HOME, 'ur10e'), forward(HOME, 'ur10'))
