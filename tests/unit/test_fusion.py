from types import SimpleNamespace

import numpy as np
import pytest

from common.geometry import look_at
from common.robot_model import sia5d
from services.sensor_fusion.fusion import (
    depth_points_cell,
    register_depth_to_thermal,
    rgb_ma,
    temperatures_at,
)
from services.workcell_sim.motion import ProceduralEpisodes
from services.workcell_sim.world import RobotGeometry, Workcell
from tools.simcell import pinhole


def _camera(eye, target, width=80, height=60, f=60.0):
    centre = ((width - 1) / 2, (height - 1) / 2)
    return SimpleNamespace(width=width, height=height, fx=f, fy=f, cx=centre[0], cy=centre[1],
                           pose_cell_from_camera=look_at(eye, target))  # fmt: skip


def test_rgb_ma_windows():
    thermal = np.array([[25.0, 30.0, 35.0, 40.0, 45.0]])
    depth = np.array([[0.0, 0.5, 3.25, 6.0, 9.0]])
    image = rgb_ma(thermal, depth)
    assert image.dtype == np.uint8 and image.shape == (1, 5, 3)
    assert list(image[0, :, 0]) == [0, 0, 127, 255, 255]
    assert list(image[0, :, 1]) == [0, 0, 127, 255, 255]
    assert not image[..., 2].any()
    with pytest.raises(ValueError):
        rgb_ma(thermal, depth[:, :3])


def test_registration_of_a_wall_seen_by_two_cameras():
    # A wall at x = 3 seen by a depth camera and by a thermal camera 0.1 m beside it.
    depth_camera = _camera((0.0, 0.0, 1.0), (3.0, 0.0, 1.0))
    thermal_camera = _camera((0.0, 0.1, 1.0), (3.0, 0.1, 1.0), width=40, height=30, f=30.0)
    depth_mm = np.full((60, 80), 3000, dtype=np.uint16)
    registered = register_depth_to_thermal(depth_mm, depth_camera, thermal_camera)
    assert registered.shape == (30, 40)
    covered = registered > 0
    assert covered.mean() > 0.8
    assert np.allclose(registered[covered], 3.0, atol=1e-6)


def test_thermal_point_cloud_of_a_simulated_worker():
    model = sia5d()
    q = np.zeros(7)
    centres, radii, _ = model.link_spheres(q)
    robot = RobotGeometry(np.column_stack([centres, radii]), model.link_transforms(q)[1:, :3, 3])
    cell = Workcell(ProceduralEpisodes(2), seed=2)
    frames = cell.step(10.0, robot)
    assert frames.truth.worker_present
    rig = {c.camera_id: c for c in cell.rig}
    thermal, kinect = pinhole(rig["thermal"]), pinhole(rig["kinect"])
    heat = frames.temperature_c["thermal"]
    registered = register_depth_to_thermal(frames.depth_mm["kinect"], kinect, thermal)
    assert (registered > 0).mean() > 0.5
    # The head is skin; a point on the free table top is at room temperature.
    head = frames.truth.keypoints[0]
    face = head + 0.1 * (rig["thermal"].pose_cell_from_camera[:3, 3] - head) / np.linalg.norm(
        rig["thermal"].pose_cell_from_camera[:3, 3] - head
    )
    table = np.array([0.2, -0.6, 0.0])
    temps = temperatures_at(np.array([face, table]), heat, thermal, registered)
    assert temps[0] > 33.0, temps
    assert 20.0 < temps[1] < 25.0, temps
    # An image of another size than the intrinsics is refused, not read at another spot.
    with pytest.raises(ValueError, match="thermal image of shape"):
        temperatures_at(np.array([face]), np.repeat(np.repeat(heat, 2, 0), 2, 1), thermal)
    points = depth_points_cell(frames.depth_mm["kinect"], kinect)
    # Every valid reading, those beyond the range (the far wall) being 0 in the frame.
    assert points.shape[1] == 3 and len(points) == int((frames.depth_mm["kinect"] > 0).sum())
