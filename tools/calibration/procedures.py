"""The two calibration procedures of Costanzo et al., run on frames the simulator renders.

Depth camera to robot: a sphere on the TCP is moved through robot poses; in each depth frame
it is found with MSAC (radius known) near where a rough camera pose expects it; the camera
pose is solved from the found centres and the TCP positions, then the search is repeated
around the solved pose and solved again. Depth camera to thermal camera: a board of heated
spheres is shown at several placements; the depth camera finds the spheres in its
foreground (background subtraction, clustering, MSAC), the thermal camera sees hot spots; a
rough thermal pose pairs them, PnP solves the pose. Both compare the result with the
simulator's ground-truth poses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from common.robot_model import sia5d
from services.robot_bridge.trajectory import default_sia5d_task
from services.sensor_fusion.calibration import (
    CameraCalibration,
    ThermalCalibration,
    calibrate_thermal,
    fit_sphere_msac,
    hot_spots,
    match_points,
    pose_error,
    project_camera,
    solve_sphere_correspondences,
    sphere_candidates,
)
from services.sensor_fusion.clustering import euclidean_clusters
from services.sensor_fusion.segmentation import (
    BackgroundModel,
    foreground_mask,
    pixels_to_cell_points,
)
from services.workcell_sim.cameras import CameraSpec, default_camera_rig
from tools.calibration.scenes import CalibrationScene, Targets, heated_board, perturbed_pose
from tools.simcell import robot_geometry

FloatArray = NDArray[np.float64]
Progress = Callable[[int, int], None]
# The paper's mean positioning errors, for comparison.
PAPER_ERROR_M = {"kinect": 0.015, "realsense": 0.042}


@dataclass(frozen=True)
class Guess:
    """How far the starting pose (the nominal mounting) is from the true one."""

    translation_m: float = 0.05
    rotation_deg: float = 3.0


@dataclass(frozen=True)
class DepthRobotResult:
    camera_id: str
    poses: int  # robot poses tried
    centres_camera: FloatArray  # the found sphere centres, camera frame (M, 3)
    tcp_cell: FloatArray  # the sphere centre from the robot's kinematics, cell frame (M, 3)
    calibration: CameraCalibration
    truth_pose: FloatArray
    guess_pose: FloatArray
    error_vs_truth: tuple[float, float] = field(default=(0.0, 0.0))  # metres, degrees


def _camera_points(depth_mm: NDArray[np.uint16], camera: CameraSpec) -> NDArray[np.float32]:
    intrinsics = camera.intrinsics
    return pixels_to_cell_points(depth_mm, depth_mm > 0, intrinsics, np.eye(4))


def _in_camera(pose_cell_from_camera: FloatArray, points_cell: FloatArray) -> FloatArray:
    inverse = np.linalg.inv(pose_cell_from_camera)
    return np.asarray(points_cell) @ inverse[:3, :3].T + inverse[:3, 3]


def teach_poses(
    cell: CalibrationScene,
    camera: CameraSpec,
    count: int,
    radius_m: float,
    offset_m: float,
    rng: np.random.Generator,
    attempts: int = 4000,
) -> tuple[list[FloatArray], list[FloatArray]]:
    """Robot poses (joints, sphere centre) where the camera sees the whole sphere, above the
    table and clear of the robot's own links, spread as far apart as the robot reaches: what
    an integrator would teach with the pendant and a look at the camera image. A wide spread
    matters: the camera's rotation is only as good as the lever arm between the poses."""
    model = sia5d()
    home = default_sia5d_task(model).evaluate(0.0)[0]
    lower = np.array([j.lower for j in model.joints])
    upper = np.array([j.upper for j in model.joints])
    spread = np.array([1.2, 0.7, 0.6, 0.6, 0.9, 0.9, 0.6])
    joints, centres = [], []
    for _ in range(attempts):
        if len(joints) == 5 * count:  # candidates to pick the spread-out set from
            break
        q = np.clip(home + rng.uniform(-1.0, 1.0, len(home)) * spread, lower, upper)
        centre = (model.tcp_pose(q) @ np.array([0.0, 0.0, offset_m, 1.0]))[:3]
        if _teachable(cell, camera, model, q, centre, radius_m):
            joints.append(q)
            centres.append(centre)
    chosen = _farthest_points(np.array(centres).reshape(-1, 3), count)
    return [joints[i] for i in chosen], [centres[i] for i in chosen]


def _teachable(cell, camera, model, q, centre, radius_m: float) -> bool:
    if not 0.2 < centre[2] < 1.2:
        return False
    links, radii, _ = model.link_spheres(q)
    if np.min(np.linalg.norm(links - centre, axis=1) - radii) < radius_m + 0.01:
        return False
    depth = _in_camera(camera.pose_cell_from_camera, centre[None])[0, 2]
    disk = np.pi * (camera.intrinsics.fx * radius_m / max(depth, 0.1)) ** 2
    seen = cell.target_pixels(camera.camera_id, robot_geometry(model, q),
                              Targets(centre[None], radius_m))[0]  # fmt: skip
    return bool(seen >= 0.9 * disk)


def _farthest_points(points: FloatArray, count: int) -> list[int]:
    if len(points) == 0:
        return []
    chosen = [int(np.linalg.norm(points - points.mean(axis=0), axis=1).argmax())]
    nearest = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < min(count, len(points)):
        chosen.append(int(nearest.argmax()))
        nearest = np.minimum(nearest, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return chosen


def calibrate_depth_to_robot(
    camera_id: str = "kinect",
    *,
    poses: int = 12,
    radius_m: float = 0.06,
    offset_m: float = 0.12,
    search_m: float = 0.35,
    guess: Guess = Guess(),
    seed: int = 1,
    progress: Progress | None = None,
) -> DepthRobotResult:
    """The sphere (radius `radius_m`, `offset_m` beyond the TCP along the tool axis) through
    `poses` robot poses, seen by `camera_id`; the camera pose solved and checked."""
    rng = np.random.default_rng(seed)
    rig = default_camera_rig()
    cell = CalibrationScene(rig, seed)
    camera = cell.cameras[camera_id]
    if camera.kind != "depth":
        raise ValueError(f"{camera_id} is not a depth camera")
    guess_pose = perturbed_pose(
        camera.pose_cell_from_camera, rng, guess.translation_m, guess.rotation_deg
    )
    model = sia5d()
    joints, centres_cell = teach_poses(cell, camera, poses, radius_m, offset_m, rng)
    candidates = []
    for i, (q, centre) in enumerate(zip(joints, centres_cell, strict=True)):
        depth_mm = cell.depth_mm(camera_id, robot_geometry(model, q),
                                 Targets(centre[None], radius_m))  # fmt: skip
        expected = _in_camera(guess_pose, centre[None])[0]
        candidates.append(sphere_candidates(_camera_points(depth_mm, camera), radius_m, expected,
                                            search_m=search_m))  # fmt: skip
        if progress is not None:
            progress(i + 1, len(joints))
    tcp = np.array(centres_cell)
    calibration, choice = solve_sphere_correspondences(candidates, tcp, rng=rng)
    found = choice >= 0
    centres = np.array([candidates[i][choice[i]] for i in np.flatnonzero(found)])
    return DepthRobotResult(
        camera_id, len(joints), centres, tcp[found], calibration,
        camera.pose_cell_from_camera, guess_pose,
        pose_error(calibration.pose_cell_from_camera, camera.pose_cell_from_camera),
    )  # fmt: skip


@dataclass(frozen=True)
class DepthThermalResult:
    depth_camera_id: str
    placements: int
    centres_depth: FloatArray  # matched sphere centres in the depth camera frame (M, 3)
    pixels_thermal: FloatArray  # their hot spots in the thermal image (M, 2)
    calibration: ThermalCalibration
    truth_pose: FloatArray  # depth camera from thermal camera
    guess_pose: FloatArray
    error_vs_truth: tuple[float, float]
    example_image: NDArray[np.float32]  # the thermal frame of the first placement
    example_pixels: FloatArray  # its hot spots
    example_reprojected: FloatArray  # the depth centres of that placement through the result


def board_placements(
    depth_camera: CameraSpec, count: int, rng: np.random.Generator
) -> list[tuple[FloatArray, tuple[float, float, float]]]:
    """Board centres 1.4-2.6 m in front of the depth camera, off-axis by up to 0.35 m."""
    placements = []
    for _ in range(count):
        local = np.array([rng.uniform(-0.35, 0.35), rng.uniform(-0.2, 0.2), rng.uniform(1.4, 2.6)])
        centre = depth_camera.pose_cell_from_camera[:3, :3] @ local
        centre += depth_camera.pose_cell_from_camera[:3, 3]
        rpy = tuple(float(a) for a in rng.uniform(-0.4, 0.4, 3))
        placements.append((centre, rpy))
    return placements


def _sphere_centres_in_foreground(
    depth_mm, background: BackgroundModel, camera: CameraSpec, radius_m: float
) -> FloatArray:
    intrinsics = camera.intrinsics
    mask = foreground_mask(depth_mm, background, 0.03)
    points = pixels_to_cell_points(depth_mm, mask, intrinsics, np.eye(4)).astype(np.float64)
    if len(points) == 0:
        return np.zeros((0, 3))
    labels = euclidean_clusters(points, 0.03, 20)
    centres = []
    for label in range(labels.max() + 1):
        fit = fit_sphere_msac(points[labels == label], radius_m, threshold_m=0.006)
        if fit is not None and fit.inliers.sum() >= 20:
            centres.append(fit.centre)
    return np.array(centres).reshape(-1, 3)


def _pair_views(views, pose_depth_from_thermal, thermal, gate_px: float):
    centres, pixels = [], []
    for found, spots, _ in views:
        predicted = project_camera(_in_camera(pose_depth_from_thermal, found), thermal)
        for a, b in match_points(predicted, spots, max_distance=gate_px):
            centres.append(found[a])
            pixels.append(spots[b])
    return np.array(centres).reshape(-1, 3), np.array(pixels).reshape(-1, 2)


def calibrate_depth_to_thermal(
    depth_camera_id: str = "kinect",
    *,
    placements: int = 6,
    radius_m: float = 0.04,
    spacing_m: float = 0.3,
    sphere_c: float = 60.0,
    hot_threshold_c: float = 50.0,
    background_frames: int = 10,
    guess: Guess = Guess(),
    seed: int = 1,
    progress: Progress | None = None,
) -> DepthThermalResult:
    """A board of five heated spheres at `placements` places before both cameras."""
    rng = np.random.default_rng(seed)
    rig = default_camera_rig()
    cell = CalibrationScene(rig, seed)
    depth_camera, thermal = cell.cameras[depth_camera_id], cell.cameras["thermal"]
    truth = np.linalg.inv(depth_camera.pose_cell_from_camera) @ thermal.pose_cell_from_camera
    guess_pose = perturbed_pose(truth, rng, guess.translation_m, guess.rotation_deg)
    robot = robot_geometry(sia5d(), np.zeros(7))  # still, at home: part of the background
    background = BackgroundModel.fit(
        [cell.depth_mm(depth_camera_id, robot, None) for _ in range(background_frames)],
        depth_camera_id,
    )
    views = []  # per placement: sphere centres in the depth frame, hot spots, the image
    for i, (centre, rpy) in enumerate(board_placements(depth_camera, placements, rng)):
        targets = Targets(heated_board(centre, rpy, spacing_m), radius_m, sphere_c)
        found = _sphere_centres_in_foreground(
            cell.depth_mm(depth_camera_id, robot, targets), background, depth_camera, radius_m
        )
        image = cell.temperature_c("thermal", robot, targets)
        views.append((found, hot_spots(image, hot_threshold_c), image))
        if progress is not None:
            progress(i + 1, placements)
    estimate = guess_pose
    # Pair from the rough pose first (spheres are ~100 px apart, so a wide gate still pairs
    # right), solve robustly, then pair again tightly around the solution and solve again.
    for gate_px, robust in ((60.0, True), (3.0, False)):
        centres, pixels = _pair_views(views, estimate, thermal.intrinsics, gate_px)
        calibration = calibrate_thermal(centres, pixels, thermal.intrinsics, estimate,
                                        robust=robust)  # fmt: skip
        estimate = calibration.pose_depth_from_thermal
    found, spots, image = views[0]
    reprojected = project_camera(_in_camera(estimate, found), thermal.intrinsics)
    return DepthThermalResult(
        depth_camera_id, placements, centres, pixels, calibration, truth,
        guess_pose, pose_error(calibration.pose_depth_from_thermal, truth), image, spots,
        reprojected,
    )  # fmt: skip
