"""Person-detector training frames from the workcell simulator, deterministic for a seed.

Consumes a seed and a frame count; runs `Workcell` (decoys on: mannequin, coat rack, hot robot
motors, tools) with procedural workers at random times and robot poses, plus every fifth frame
with no worker at all (`Workcell(None, ...)`). Produces a `DetectorDataset`:

- `images`: uint8 (N, 2, 288, 382), channel 0 = thermal (the RGB-MA R channel), channel 1 =
  depth registered to the thermal camera from the kinect (the RGB-MA G channel);
- `boxes`: per frame the ground-truth person box of the worker in thermal pixels, or None when
  the worker is absent or out of view. The box is the bounding rectangle of the points sampled
  on the worker's capsules that the thermal camera sees (in the image and not hidden behind
  something nearer in the registered depth). The mannequin never gets a box.
- `head_uv`: the projected head keypoint per frame (NaN when there is no worker), for checks;
- `worker_present`: whether the simulator had a worker in the cell for the frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from common.geometry import Capsules
from common.robot_model import sia5d
from services.robot_bridge.trajectory import default_sia5d_task
from services.sensor_fusion.fusion import Pinhole, project, register_depth_to_thermal, rgb_ma
from services.sensor_fusion.validation import PersonBox
from services.workcell_sim.body import KEYPOINT_INDEX
from services.workcell_sim.motion import EPISODE_S, ProceduralEpisodes
from services.workcell_sim.world import Workcell, worker_body
from tools.simcell import pinhole, robot_at

DEPTH_CAMERA = "kinect"
ABSENT_EVERY = 5  # every 5th frame is rendered with no worker in the cell
EPISODES = 8  # procedural episodes the random times are drawn from
OCCLUSION_TOLERANCE_M = 0.15
MIN_VISIBLE_POINTS = 20  # fewer visible samples than this: the worker is out of view
VARIANT_CHANNELS = {"dt": (0, 1), "d": (1,), "t": (0,)}


@dataclass
class DetectorDataset:
    images: NDArray[np.uint8]
    boxes: list[PersonBox | None]
    head_uv: NDArray[np.float64]
    worker_present: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.boxes)

    def inputs(self, variant: str, index: slice | NDArray[np.intp] | None = None) -> torch.Tensor:
        """Float network input in [0, 1] with the variant's channels (dt, d or t)."""
        images = self.images if index is None else self.images[index]
        selected = images[:, list(VARIANT_CHANNELS[variant])]
        return torch.from_numpy(selected.astype(np.float32) / 255.0)


def capsule_surface_points(capsules: Capsules, per_capsule: int = 160) -> NDArray[np.float64]:
    """Points spread over the capsules' surfaces (cylinder part and both caps), fixed pattern."""
    rng = np.random.default_rng(0)
    points = []
    for a, b, radius in zip(capsules.a, capsules.b, capsules.radii, strict=True):
        axis = b - a
        length = float(np.linalg.norm(axis))
        unit = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
        # Points on a sphere, stretched along the axis: the capsule's surface.
        directions = rng.normal(size=(per_capsule, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        along = rng.uniform(0.0, 1.0, per_capsule)
        side = directions @ unit
        centre = np.where(side[:, None] >= 0, b, a) if length > 1e-9 else a
        on_cylinder = rng.uniform(size=per_capsule) < length / (length + 2 * radius)
        radial = directions - side[:, None] * unit
        radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
        cylinder = a + along[:, None] * axis + radius * radial
        caps = centre + radius * directions
        points.append(np.where(on_cylinder[:, None], cylinder, caps))
    return np.vstack(points)


def visible_box(
    points_cell: NDArray[np.float64], thermal: Pinhole, registered_depth_m: NDArray
) -> PersonBox | None:
    """Bounding rectangle of the points the thermal camera sees; None if too few."""
    col, row, z, inside = project(points_cell, thermal)
    nearest = registered_depth_m[row, col]
    seen = inside & ((nearest <= 0) | (z <= nearest + OCCLUSION_TOLERANCE_M))
    if seen.sum() < MIN_VISIBLE_POINTS:
        return None
    col, row = col[seen], row[seen]
    return PersonBox(
        float(col.min()), float(row.min()), float(col.max() + 1), float(row.max() + 1), 1.0
    )


def generate(
    frames: int, seed: int, progress: Callable[[int, int], None] | None = None
) -> DetectorDataset:
    """`frames` simulator frames for `seed`; every ABSENT_EVERY-th one without a worker."""
    rng = np.random.default_rng(seed)
    robot_model = sia5d()
    task = default_sia5d_task(robot_model)
    motion = ProceduralEpisodes(seed)
    present_cell = Workcell(motion, seed=seed, decoys=True)
    absent_cell = Workcell(None, seed=seed + 1, decoys=True)
    specs = {camera.camera_id: camera for camera in present_cell.rig}
    thermal = pinhole(specs["thermal"])
    depth_camera = pinhole(specs[DEPTH_CAMERA])
    images = np.zeros((frames, 2, thermal.height, thermal.width), dtype=np.uint8)
    boxes: list[PersonBox | None] = []
    head_uv = np.full((frames, 2), np.nan)
    present = np.zeros(frames, dtype=bool)
    head = KEYPOINT_INDEX["head"]
    for i in range(frames):
        absent = i % ABSENT_EVERY == ABSENT_EVERY - 1
        t = float(rng.uniform(0.0, EPISODES * EPISODE_S))
        robot_t = float(rng.uniform(0.0, 60.0))
        cell = absent_cell if absent else present_cell
        frame = cell.step(t, robot_at(robot_model, task, robot_t))
        depth_m = register_depth_to_thermal(frame.depth_mm[DEPTH_CAMERA], depth_camera, thermal)
        fused = rgb_ma(frame.temperature_c["thermal"], depth_m)
        images[i] = fused[..., :2].transpose(2, 0, 1)
        box = None
        pose = None if absent else motion.pose_at(t)
        if pose is not None and frame.truth.worker_present:
            present[i] = True
            capsules, _ = worker_body(pose, motion.dims, present_cell.layout.floor_z)
            box = visible_box(capsule_surface_points(capsules), thermal, depth_m)
            uv, z = specs["thermal"].project(frame.truth.keypoints[head][None])
            if z[0] > 0:
                head_uv[i] = uv[0]
        boxes.append(box)
        if progress is not None:
            progress(i + 1, frames)
    return DetectorDataset(images, boxes, head_uv, present)
