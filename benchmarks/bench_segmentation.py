"""Benchmark of one depth camera's segmentation stages on one core.

Consumes simulated kinect frames (512x424) of the cell with the procedural worker at the
table and the robot at q = 0, against a background fitted on 20 frames of the empty cell.
Prints, per stage, the mean / p50 / p99 time in ms: background subtraction (F-PREMO eq. 11,
goal < 1 ms), back-projection of the foreground pixels into the cell frame and voxel
downsampling, plus the foreground point and voxel counts.

    python benchmarks/bench_segmentation.py --frames 300 --seed 1
"""

from __future__ import annotations

import one_core  # first: numpy on one thread, the repository importable

# isort: split


import argparse
import time
from collections.abc import Callable

import cv2
import numpy as np

from common.robot_model import sia5d
from services.sensor_fusion.segmentation import (
    BackgroundModel,
    foreground_mask,
    pixels_to_cell_points,
    voxel_downsample,
)
from services.workcell_sim.motion import ProceduralEpisodes
from services.workcell_sim.world import RobotGeometry, Workcell

CAMERA = "kinect"
EPS_BS_M = 0.03
MASK_GOAL_MS = 1.0


def robot_at_home() -> RobotGeometry:
    model = sia5d()
    q = np.zeros(model.n_joints)
    centres, radii, _ = model.link_spheres(q)
    return RobotGeometry(np.column_stack([centres, radii]), model.link_transforms(q)[1:, :3, 3])


def timed(function: Callable, *args: object) -> tuple[object, float]:
    start = time.perf_counter()
    result = function(*args)
    return result, (time.perf_counter() - start) * 1e3


def summary(name: str, ms: list[float]) -> str:
    values = np.array(ms)
    return (
        f"{name:<22}: mean {values.mean():.3f} ms, p50 {np.median(values):.3f} ms, "
        f"p99 {np.percentile(values, 99):.3f} ms"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames to time")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--voxel", type=float, default=0.03, help="voxel edge in metres")
    args = parser.parse_args()
    one_core.pin()
    cv2.setNumThreads(1)
    robot = robot_at_home()
    empty = Workcell(None, seed=args.seed + 100)
    background = BackgroundModel.fit(
        [empty.step(i / 30, robot).depth_mm[CAMERA] for i in range(20)], CAMERA, max_range_m=4.5
    )
    cell = Workcell(ProceduralEpisodes(args.seed), seed=args.seed)
    spec = cell.rig[0]
    intrinsics = spec.intrinsics
    pose = spec.pose_cell_from_camera
    # Frames are rendered up front so that only segmentation is timed; the worker is at the
    # table from about 8 s into an episode.
    frames = [cell.step(8.0 + i / 30, robot).depth_mm[CAMERA] for i in range(args.frames)]
    foreground_mask(frames[0], background, EPS_BS_M)  # builds the cached per-pixel limits
    mask_ms, points_ms, voxel_ms, counts, voxels = [], [], [], [], []
    for depth in frames:
        mask, t_mask = timed(foreground_mask, depth, background, EPS_BS_M)
        points, t_points = timed(pixels_to_cell_points, depth, mask, intrinsics, pose)
        down, t_voxel = timed(voxel_downsample, points, args.voxel)
        mask_ms.append(t_mask)
        points_ms.append(t_points)
        voxel_ms.append(t_voxel)
        counts.append(len(points))
        voxels.append(len(down))
    total = np.array(mask_ms) + np.array(points_ms) + np.array(voxel_ms)
    print(f"frames timed          : {args.frames} ({CAMERA} 512x424, voxel {args.voxel} m)")
    print(summary("foreground_mask", mask_ms))
    print(summary("pixels_to_cell_points", points_ms))
    print(summary("voxel_downsample", voxel_ms))
    print(summary("total", list(total)))
    print(f"foreground points     : mean {np.mean(counts):.0f}, max {np.max(counts)}")
    print(f"voxels after downsample: mean {np.mean(voxels):.0f}, max {np.max(voxels)}")
    mean_mask = float(np.mean(mask_ms))
    verdict = "met" if mean_mask < MASK_GOAL_MS else "NOT met"
    print(f"goal foreground_mask < {MASK_GOAL_MS:.0f} ms: {mean_mask:.3f} ms ({verdict})")


if __name__ == "__main__":
    main()
