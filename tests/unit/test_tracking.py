import numpy as np
import pytest

from common.robot_model import sia5d
from services.sensor_fusion.closest import closest_pair
from services.sensor_fusion.tracking import (
    ClosestPointTracker,
    robot_motion,
    robot_point_velocity,
    sphere_approach_speeds,
)

MODELS = ({"motion_model": "constant_velocity", "accel_sigma": 0.5},
          {"motion_model": "constant_acceleration", "jerk_sigma": 2.0})  # fmt: skip


@pytest.mark.parametrize("model", MODELS)
def test_constant_velocity_is_recovered_from_noisy_points(model):
    rng = np.random.default_rng(1)
    tracker = ClosestPointTracker(**model, measurement_sigma=0.01)
    velocity = np.array([-0.8, 0.3, 0.0])
    for i in range(60):
        t = i / 30
        noisy = np.array([1.2, 0.0, 0.3]) + velocity * t + rng.normal(0, 0.01, 3)
        tracked = tracker.update(noisy, t, cluster_id=1)
    assert not tracked.restarted
    assert np.allclose(tracked.velocity, velocity, atol=0.08)
    assert tracked.covariance.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(tracked.covariance) > 0)


def test_constant_acceleration_catches_up_with_a_reach_the_velocity_model_lags():
    # A hand from rest at 10 m/s^2 for 0.3 s (to 3 m/s, a fast UE ADL reach), seen at 30 Hz.
    lag = {}
    for model in ("constant_velocity", "constant_acceleration"):
        tracker = ClosestPointTracker(motion_model=model)
        for i in range(25):
            accelerating = min(max(i / 30 - 0.5, 0.0), 0.3)
            position = np.array([5.0 * accelerating**2, 0.0, 0.0])
            tracked = tracker.update(position, i / 30, cluster_id=1)
        lag[model] = 10.0 * accelerating - tracked.velocity[0]
    assert abs(lag["constant_acceleration"]) < 0.1 and lag["constant_velocity"] > 0.9


def test_an_unknown_motion_model_is_refused():
    with pytest.raises(ValueError, match="motion_model"):
        ClosestPointTracker(motion_model="constant_jerk")


def test_restarts_on_jump_new_cluster_and_gap():
    tracker = ClosestPointTracker(jump_m=0.25, max_gap_s=0.5)
    assert tracker.update(np.zeros(3), 0.0, 1).restarted
    assert not tracker.update(np.array([0.01, 0, 0]), 1 / 30, 1).restarted
    # The closest point moves from the hand to the elbow: 0.3 m at once.
    jumped = tracker.update(np.array([0.31, 0, 0]), 2 / 30, 1)
    assert jumped.restarted and np.allclose(jumped.velocity, 0)
    assert tracker.update(np.array([0.31, 0, 0]), 3 / 30, cluster_id=2).restarted
    assert tracker.update(np.array([0.31, 0, 0]), 3 / 30 + 0.6, cluster_id=2).restarted
    assert tracker.update(np.array([0.31, 0, 0]), 3 / 30 + 0.6, cluster_id=2).restarted  # dt = 0


def test_robot_point_velocity_matches_finite_differences():
    model = sia5d()
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.5, 0.5, 7)
    q_dot = rng.uniform(-1, 1, 7)
    link = 6
    frames = model.link_transforms(q)
    local = np.array([0.05, 0.02, -0.01])
    point = frames[link, :3, :3] @ local + frames[link, :3, 3]
    dt = 1e-6
    later = model.link_transforms(q + q_dot * dt)
    moved = later[link, :3, :3] @ local + later[link, :3, 3]
    assert np.allclose(robot_point_velocity(model, q, q_dot, link, point), (moved - point) / dt,
                       atol=1e-4)  # fmt: skip


def test_sphere_approach_speeds_towards_each_spheres_target():
    model = sia5d()
    q, q_dot = np.zeros(model.n_joints), np.zeros(model.n_joints)
    q_dot[0] = 1.0  # the base joint turns at 1 rad/s
    centres, radii, links = model.link_spheres(q)
    spheres = np.column_stack([centres, radii])
    velocities = model.point_jacobian(q, links, centres) @ q_dot
    # Targets 0.5 m ahead of each centre along its own velocity: approaching at its speed;
    # behind it: receding.
    speed = np.linalg.norm(velocities, axis=1)
    ahead = centres + 0.5 * velocities / np.maximum(speed, 1e-12)[:, None]
    moving = speed > 1e-6
    approach = sphere_approach_speeds(model, q, q_dot, spheres, links, ahead)
    assert np.allclose(approach[moving], speed[moving])
    behind = centres - 0.5 * velocities / np.maximum(speed, 1e-12)[:, None]
    receding = sphere_approach_speeds(model, q, q_dot, spheres, links, behind)
    assert np.allclose(receding[moving], -speed[moving])
    # A target at a centre: the whole speed counts.
    at_centre = sphere_approach_speeds(model, q, q_dot, spheres, links, centres)
    assert np.allclose(at_centre, speed)


def test_robot_motion_at_the_closest_pair_of_a_point_cloud():
    model = sia5d()
    q, q_dot = np.zeros(model.n_joints), np.zeros(model.n_joints)
    q_dot[0] = 1.0
    centres, radii, links = model.link_spheres(q)
    spheres = np.column_stack([centres, radii])
    points = np.random.default_rng(3).uniform([0.3, -0.6, 0.0], [1.2, 0.6, 1.2], (200, 3))
    pair = closest_pair(points, spheres, links)
    motion = robot_motion(model, q, q_dot, spheres, links, pair)
    v_robot = robot_point_velocity(model, q, q_dot, pair.link_index, pair.robot_point)
    assert np.array_equal(motion.point_velocity, v_robot)
    # The closest pair's own sphere has no gap; every other lies as far or farther.
    assert motion.sphere_gaps[pair.sphere_index] == pytest.approx(0.0, abs=1e-12)
    assert (motion.sphere_gaps >= 0.0).all()
    assert np.allclose(motion.sphere_gaps, pair.sphere_gaps - pair.distance_m)
    assert np.array_equal(motion.sphere_approach, sphere_approach_speeds(
        model, q, q_dot, spheres, links, pair.sphere_nearest))  # fmt: skip
