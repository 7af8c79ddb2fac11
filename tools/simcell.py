"""Small adapters from the simulator's objects to what the perception modules take."""

from __future__ import annotations

import functools
from types import SimpleNamespace

import numpy as np

from common.robot_model import RobotModel, sia5d
from services.robot_bridge.trajectory import CyclicTask, default_sia5d_task
from services.sensor_fusion.fusion import Pinhole
from services.sensor_fusion.pipeline import (
    DepthCamera,
    PerceptionConfig,
    PerceptionPipeline,
    robot_pixels,
)
from services.sensor_fusion.segmentation import BackgroundModel
from services.workcell_sim.cameras import CameraSpec
from services.workcell_sim.world import FrameSet, RobotGeometry, Workcell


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
    rig: tuple[CameraSpec, ...],
    empty_frames: list[FrameSet],
    robot: RobotGeometry | list[RobotGeometry] | None = None,
) -> dict[str, DepthCamera]:
    """The rig's depth cameras for the perception pipeline, each with a background model
    fitted on frame sets of the empty cell, leaving out the pixels of the robot as each frame
    shows it (`robot`: one pose, or one per frame), as sensor fusion does."""
    padding = PerceptionConfig().robot_padding_m
    poses = robot if isinstance(robot, list) else [robot] * len(empty_frames)
    cameras = {}
    for spec in rig:
        if spec.kind != "depth":
            continue
        frames = [f.depth_mm[spec.camera_id] for f in empty_frames]
        on_robot = None
        if robot is not None:
            on_robot = [robot_pixels(f, spec.intrinsics, spec.pose_cell_from_camera,
                                     pose.link_spheres, padding)
                        for f, pose in zip(frames, poses, strict=True)]  # fmt: skip
        background = BackgroundModel.fit(frames, spec.camera_id, robot_pixels=on_robot)
        cameras[spec.camera_id] = DepthCamera(
            spec.camera_id, spec.intrinsics, spec.pose_cell_from_camera, background
        )
    return cameras


@functools.cache
def commissioned_cameras(
    seed: int = 0, background_frames: int = 12, frame_rate_hz: float = 30.0, cycles: int = 2
) -> dict[str, DepthCamera]:
    """The rig's depth cameras as sensor fusion has them once a cell is commissioned: the
    backgrounds fitted on the empty cell with the robot at the start of its task, then what
    the robot hid there learned over `cycles` task cycles with nobody in the cell (some of it
    is uncovered for a frame a cycle). Cached: a scenario worker makes them once."""
    model = sia5d()
    task = default_sia5d_task(model)
    empty = Workcell(None, seed=seed, decoys=False)
    start = robot_at(model, task, 0.0)
    frames = [empty.step(i / frame_rate_hz, start) for i in range(background_frames)]
    pipeline = PerceptionPipeline(PerceptionConfig(), depth_cameras(empty.rig, frames, start))
    for t in np.arange(0.0, cycles * task.period, 1.0 / frame_rate_hz):
        centres, radii, links = model.link_spheres(task.evaluate(float(t))[0])
        pipeline.process(empty.step(float(t), robot_at(model, task, float(t))).depth_mm,
                         np.column_stack([centres, radii]), links, float(t))  # fmt: skip
    return dict(pipeline.cameras)
