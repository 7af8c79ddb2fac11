"""Small adapters from the simulator's objects to what the perception modules take."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from common.robot_model import RobotModel
from services.robot_bridge.trajectory import CyclicTask
from services.sensor_fusion.fusion import Pinhole
from services.sensor_fusion.pipeline import DepthCamera
from services.sensor_fusion.segmentation import BackgroundModel
from services.workcell_sim.cameras import CameraSpec
from services.workcell_sim.world import FrameSet, RobotGeometry


def pinhole(camera: CameraSpec) -> Pinhole:
    """The flat camera fields `fusion` expects, from a simulator camera spec."""
    k = camera.intrinsics
    return SimpleNamespace(
        width=k.width, height=k.height, fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy,
        pose_cell_from_camera=camera.pose_cell_from_camera,
    )  # fmt: skip


def robot_geometry(model: RobotModel, q: np.ndarray) -> RobotGeometry:
    """The robot as the simulator renders it at joint positions q."""
    centres, radii, _ = model.link_spheres(q)
    return RobotGeometry(np.column_stack([centres, radii]), model.link_transforms(q)[1:, :3, 3])


def robot_at(model: RobotModel, task: CyclicTask, t: float) -> RobotGeometry:
    """The robot on its task path at time t."""
    q, _ = task.evaluate(t)
    return robot_geometry(model, q)


def depth_cameras(
    rig: tuple[CameraSpec, ...], empty_frames: list[FrameSet]
) -> dict[str, DepthCamera]:
    """The rig's depth cameras for the perception pipeline, each with a background model
    fitted on frame sets of the empty cell."""
    cameras = {}
    for spec in rig:
        if spec.kind != "depth":
            continue
        frames = [f.depth_mm[spec.camera_id] for f in empty_frames]
        cameras[spec.camera_id] = DepthCamera(
            spec.camera_id, spec.intrinsics,
            spec.pose_cell_from_camera, BackgroundModel.fit(frames, spec.camera_id),
        )  # fmt: skip
    return cameras
