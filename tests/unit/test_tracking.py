import numpy as np

from common.robot_model import sia5d
from services.sensor_fusion.tracking import ClosestPointTracker, robot_point_velocity


def test_constant_velocity_is_recovered_from_noisy_points():
    rng = np.random.default_rng(1)
    tracker = ClosestPointTracker(accel_sigma=0.5, measurement_sigma=0.01)
    velocity = np.array([-0.8, 0.3, 0.0])
    for i in range(60):
        t = i / 30
        noisy = np.array([1.2, 0.0, 0.3]) + velocity * t + rng.normal(0, 0.01, 3)
        tracked = tracker.update(noisy, t, cluster_id=1)
    assert not tracked.restarted
    assert np.allclose(tracked.velocity, velocity, atol=0.08)
    assert tracked.covariance.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(tracked.covariance) > 0)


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
