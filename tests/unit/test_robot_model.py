"""Forward kinematics, Jacobian, spheres and limits of the robot model (SIA5D factory)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.robot_model import (
    Joint,
    LinkGeometry,
    RobotModel,
    joints_moved_on,
    matrix_to_rpy,
    rpy_to_matrix,
    sia5d,
    transform_from_xyz_rpy,
)

RNG_SEED = 20240611

# tool0 is rpy (-pi/2, -pi/2, -pi/2) on link_t.  By hand, R = Rz(-90) Ry(-90) Rx(-90):
#   Rx(-90) = [[1,0,0],[0,0,1],[0,-1,0]], Ry(-90) = [[0,0,-1],[0,1,0],[1,0,0]],
#   Rz(-90) = [[0,1,0],[-1,0,0],[0,0,1]]  ->  R = [[0,0,1],[0,-1,0],[1,0,0]]:
# the tool z axis points along link_t's x axis (out of the flange).
TOOL_ROTATION = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return sia5d()


def single_joint(index: int, angle: float) -> np.ndarray:
    q = np.zeros(7)
    q[index] = angle
    return q


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_tcp_at_zero_is_the_hand_computed_pose(robot):
    tcp = robot.tcp_pose(np.zeros(7))
    # Folded up along z (0.31 + 0.27 + 0.06) then forward along x (0.085 + 0.27 + 0.134 + 0.011).
    np.testing.assert_allclose(tcp[:3, 3], [0.5, 0.0, 0.64], atol=1e-12)
    np.testing.assert_allclose(tcp[:3, :3], TOOL_ROTATION, atol=1e-6)


def test_link_origins_at_zero(robot):
    origins = robot.link_transforms(np.zeros(7))[:, :3, 3]
    expected = [
        [0, 0, 0],  # base_link
        [0, 0, 0.31],  # link_s
        [0, 0, 0.31],  # link_l
        [0, 0, 0.58],  # link_e
        [0.085, 0, 0.58],  # link_u
        [0.355, 0, 0.64],  # link_r
        [0.355, 0, 0.64],  # link_b
        [0.489, 0, 0.64],  # link_t
    ]
    np.testing.assert_allclose(origins, expected, atol=1e-12)


@pytest.mark.parametrize(
    ("index", "angle", "tcp_xyz"),
    [
        # joint_s (+z through the origin) swings the forward reach from +x to +y.
        (0, math.pi / 2, [0.0, 0.5, 0.64]),
        # joint_l (+y at height 0.31): the offset (0.5, 0.33) from the shoulder rotates to
        # (0.33, -0.5).
        (1, math.pi / 2, [0.33, 0.0, -0.19]),
        # joint_u (-y through (0.085, 0, 0.58)): offset (0.415, 0.06) becomes (-0.06, 0.415).
        (3, math.pi / 2, [0.025, 0.0, 0.995]),
        # joint_r and joint_t turn about the x axis the tool sits on: position unchanged.
        (4, 0.7, [0.5, 0.0, 0.64]),
        (6, -1.2, [0.5, 0.0, 0.64]),
    ],
)
def test_single_joint_rotations_move_the_tcp_as_computed_by_hand(robot, index, angle, tcp_xyz):
    tcp = robot.tcp_pose(single_joint(index, angle))
    np.testing.assert_allclose(tcp[:3, 3], tcp_xyz, atol=1e-12)


def test_joint_t_rotates_the_tool_about_minus_x(robot):
    angle = 0.9
    tcp = robot.tcp_pose(single_joint(6, angle))
    np.testing.assert_allclose(tcp[:3, :3], rot_x(-angle) @ TOOL_ROTATION, atol=1e-6)


def test_base_transform_moves_everything_rigidly():
    base = transform_from_xyz_rpy([0.4, -0.2, 0.75], [0.0, 0.0, 0.6])
    mounted, plain = sia5d(base_transform=base), sia5d()
    q = np.random.default_rng(RNG_SEED).uniform(plain.lower_limits, plain.upper_limits)
    np.testing.assert_allclose(mounted.link_transforms(q), base @ plain.link_transforms(q))
    centres, _, _ = mounted.link_spheres(q)
    plain_centres, _, _ = plain.link_spheres(q)
    np.testing.assert_allclose(centres, plain_centres @ base[:3, :3].T + base[:3, 3])


def test_batched_evaluation_matches_single(robot):
    qs = np.random.default_rng(RNG_SEED).uniform(robot.lower_limits, robot.upper_limits, (4, 7))
    batch = robot.link_transforms(qs)
    for q, frames in zip(qs, batch, strict=True):
        np.testing.assert_allclose(frames, robot.link_transforms(q))
    np.testing.assert_allclose(robot.tcp_pose(qs)[2], robot.tcp_pose(qs[2]))


def test_spheres_follow_their_links(robot):
    q = np.random.default_rng(RNG_SEED).uniform(robot.lower_limits, robot.upper_limits)
    centres, radii, links = robot.link_spheres(q)
    frames = robot.link_transforms(q)
    local = np.concatenate([g.centres for g in robot.link_geometry])
    expected = np.einsum("nij,nj->ni", frames[links, :3, :3], local) + frames[links, :3, 3]
    np.testing.assert_allclose(centres, expected, atol=1e-12)
    assert centres.shape == (len(radii), 3) and links.shape == radii.shape


def test_sia5d_sphere_budget(robot):
    counts = [len(g) for g in robot.link_geometry]
    assert all(1 <= c <= 5 for c in counts), counts
    assert sum(counts) <= 30
    assert np.all(robot.sphere_radii > 0.0)


def test_point_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(RNG_SEED)
    step = 1e-6
    for _ in range(25):
        q = rng.uniform(robot.lower_limits, robot.upper_limits)
        link = int(rng.integers(0, robot.n_joints + 1))
        local_point = np.append(rng.uniform(-0.3, 0.3, 3), 1.0)

        def attached(q_eval: np.ndarray, link: int = link, p: np.ndarray = local_point):
            return (robot.link_transforms(q_eval)[link] @ p)[:3]

        numeric = np.column_stack(
            [
                (attached(q + step * e) - attached(q - step * e)) / (2 * step)
                for e in np.eye(robot.n_joints)
            ]
        )
        analytic = robot.point_jacobian(q, link, attached(q))
        np.testing.assert_allclose(analytic, numeric, atol=1e-8)
        assert np.all(analytic[:, link:] == 0.0)


def test_point_jacobian_vectorised_over_points(robot):
    rng = np.random.default_rng(RNG_SEED)
    q = rng.uniform(robot.lower_limits, robot.upper_limits)
    centres, _, links = robot.link_spheres(q)
    stacked = robot.point_jacobian(q, links, centres)
    assert stacked.shape == (len(links), 3, robot.n_joints)
    for i in (0, len(links) // 2, len(links) - 1):
        np.testing.assert_allclose(stacked[i], robot.point_jacobian(q, int(links[i]), centres[i]))


def test_tcp_velocity_from_jacobian(robot):
    rng = np.random.default_rng(RNG_SEED + 1)
    q, dq = rng.uniform(-1.0, 1.0, 7), rng.uniform(-1.0, 1.0, 7)
    tcp = robot.tcp_pose(q)[:3, 3]
    dt = 1e-7
    numeric = (robot.tcp_pose(q + dq * dt)[:3, 3] - robot.tcp_pose(q - dq * dt)[:3, 3]) / (2 * dt)
    np.testing.assert_allclose(robot.point_jacobian(q, 7, tcp) @ dq, numeric, atol=1e-7)


def test_limits(robot):
    inside = np.zeros(7)
    outside = robot.upper_limits + 0.1
    assert robot.within_limits(inside)
    assert not robot.within_limits(outside)
    assert robot.within_limits(robot.clip_to_limits(outside))
    np.testing.assert_array_equal(robot.clip_to_limits(outside), robot.upper_limits)
    assert robot.upper_limits[3] == pytest.approx(2.007128695)
    assert robot.velocity_limits[6] == pytest.approx(6.10865255)


def test_wrong_joint_count_is_refused(robot):
    with pytest.raises(ValueError, match="joint values"):
        robot.tcp_pose(np.zeros(6))
    with pytest.raises(ValueError, match="link_index"):
        robot.point_jacobian(np.zeros(7), 8, np.zeros(3))


@pytest.mark.parametrize(
    "rpy", [(0.1, -0.4, 2.0), (-1.57079637, -1.57079637, -1.57079637), (0.3, math.pi / 2, -0.2)]
)
def test_rpy_round_trip(rpy):
    rotation = rpy_to_matrix(rpy)
    np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(rotation)), rotation, atol=1e-9)


def test_joint_and_geometry_validation():
    with pytest.raises(ValueError, match="axis"):
        Joint("j", (0, 0, 0), (0, 0, 0), (0, 0, 0), -1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="lower <= upper"):
        Joint("j", (0, 0, 0), (0, 0, 0), (0, 0, 1), 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="non-negative"):
        LinkGeometry(np.zeros((1, 3)), [-0.1])


def test_model_is_immutable(robot):
    with pytest.raises(ValueError):
        robot.base_transform[0, 3] = 1.0
    with pytest.raises(AttributeError):
        robot.name = "other"  # type: ignore[misc]


def test_a_robot_state_is_moved_on_to_the_frames_only_beyond_a_millisecond():
    q, q_dot = np.zeros(7), np.full(7, 0.5)
    assert joints_moved_on(q, q_dot, 0.0009) is None  # lockstep: the state's own spheres
    assert np.allclose(joints_moved_on(q, q_dot, 0.004), 0.002)
    assert np.allclose(joints_moved_on(q, q_dot, -0.004), -0.002)  # frames before the state


def test_a_model_describes_a_state_of_its_own_robot_and_not_one_with_another_tool():
    model = sia5d()
    q = np.array([0.3, 0.5, 0.0, -0.8, 0.0, 0.4, 0.0])
    centres, _, _ = model.link_spheres(q)
    mounted = model.mounted_as(q, model.tcp_pose(q))
    assert mounted.describes(q, centres)
    offset = np.eye(4)
    offset[2, 3] = 0.2  # a gripper's TCP 0.2 m beyond the flange: the base it implies is off
    assert not model.mounted_as(q, model.tcp_pose(q) @ offset).describes(q, centres)
    assert not mounted.describes(q, centres[:-1])  # another robot
    assert not mounted.describes(q, centres + np.array([0.0, 0.0, 0.002]))
