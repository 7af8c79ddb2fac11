import numpy as np
import pytest

from common.geometry import Spheres, rotation_from_rpy
from common.robot_model import sia5d
from services.robot_bridge.trajectory import default_sia5d_task
from services.sensor_fusion.calibration import (
    calibrate_camera,
    fit_sphere_msac,
    rigid_fit,
)
from services.workcell_sim.cameras import default_camera_rig
from services.workcell_sim.render import DepthRenderer, DepthSensor
from services.workcell_sim.scene import ShapeSet, build_static_scene

RADIUS = 0.06


def _sphere_points(rng, centre, n=400, noise=0.001, outliers=40):
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    directions[:, 2] = -np.abs(directions[:, 2])  # the half facing the camera
    surface = centre + RADIUS * directions + rng.normal(0, noise, (n, 3))
    clutter = centre + rng.uniform(-0.2, 0.2, (outliers, 3))
    return np.vstack([surface, clutter])


def test_msac_finds_the_centre_despite_outliers():
    rng = np.random.default_rng(4)
    centre = np.array([0.1, -0.2, 1.8])
    fit = fit_sphere_msac(_sphere_points(rng, centre), RADIUS, rng=rng)
    assert np.linalg.norm(fit.centre - centre) < 0.002
    assert fit.inliers[:400].mean() > 0.95 and fit.inliers[400:].mean() < 0.2
    assert fit_sphere_msac(np.zeros((3, 3)), RADIUS) is None


def test_rigid_fit_recovers_a_transform():
    rng = np.random.default_rng(5)
    source = rng.uniform(-1, 1, (8, 3))
    truth = np.eye(4)
    truth[:3, :3] = rotation_from_rpy(0.3, -0.2, 1.1)
    truth[:3, 3] = [0.5, -2.0, 0.9]
    target = source @ truth[:3, :3].T + truth[:3, 3]
    assert np.allclose(rigid_fit(source, target), truth)
    with pytest.raises(ValueError):
        rigid_fit(source[:2], target[:2])


def test_kinect_calibration_on_rendered_frames():
    """A sphere on the TCP through the robot's task, seen by the simulated Kinect."""
    camera = default_camera_rig()[0]
    renderer = DepthRenderer(camera, build_static_scene())
    sensor = DepthSensor(camera, np.random.default_rng(6))
    model, task = sia5d(), default_sia5d_task()
    rays = camera.rays_camera()
    centres_camera, tcp_cell = [], []
    for tau in np.linspace(0, task.period, 9)[:-1]:
        q, _ = task.evaluate(tau)
        centre = model.tcp_pose(q)[:3, 3]
        shapes = ShapeSet(spheres=Spheres(centre[None], np.array([RADIUS])), sphere_ids=[1000])
        depth_m, ids = renderer.render(shapes)
        depth_mm = sensor.measure(depth_m)
        # The calibration tool segments the sphere; here the renderer's ids stand in for it.
        mask = (ids == 1000) & (depth_mm > 0)
        points = rays[mask] * (depth_mm[mask, None] / 1000.0)
        fit = fit_sphere_msac(points, RADIUS, threshold_m=0.006)
        assert fit is not None
        centres_camera.append(fit.centre)
        tcp_cell.append(centre)
    calibration = calibrate_camera(np.array(centres_camera), np.array(tcp_cell))
    assert calibration.mean_error_m < 0.015  # the paper's Kinect figure
    true_position = camera.pose_cell_from_camera[:3, 3]
    assert np.linalg.norm(calibration.pose_cell_from_camera[:3, 3] - true_position) < 0.05
