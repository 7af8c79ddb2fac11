"""Extrinsic calibration of the cameras (Costanzo et al.): the pure parts.

Depth camera to robot: consumes, per robot pose, the depth points near a sphere held at the
robot's TCP (camera frame) and the TCP position the robot reports (cell frame); produces the
sphere centres found with MSAC under a known-radius constraint, the camera pose in the cell
frame that best maps the found centres onto the TCP positions (least squares, Kabsch), and
the mean positioning error of that pose (the paper: 0.015 m Kinect, 0.042 m RealSense).

Depth camera to thermal camera: consumes the centres of heated spheres found in the depth
points (camera frame of the depth camera) and the hot spots of the same spheres in the thermal
image (pixels); produces the thermal camera's pose relative to the depth camera (PnP,
Levenberg-Marquardt on the reprojection error) and the reprojection error in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from common.camera import Intrinsics

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SphereFit:
    centre: FloatArray
    inliers: NDArray[np.bool_]
    rms_m: float


def _sphere_through(p: FloatArray) -> tuple[FloatArray, float] | None:
    """The sphere through four points, or None when they are (nearly) coplanar."""
    a = 2.0 * (p[1:] - p[0])
    b = (p[1:] ** 2).sum(axis=1) - (p[0] ** 2).sum()
    if abs(np.linalg.det(a)) < 1e-12:
        return None
    centre = np.linalg.solve(a, b)
    return centre, float(np.linalg.norm(p[0] - centre))


def _refine(points: FloatArray, centre: FloatArray, radius: float) -> FloatArray:
    """Gauss-Newton on the centre with the radius held: minimise sum (|p - c| - r)^2."""
    for _ in range(10):
        offsets = points - centre
        norms = np.linalg.norm(offsets, axis=1)
        norms = np.where(norms < 1e-12, 1e-12, norms)
        residual = norms - radius
        jacobian = -offsets / norms[:, None]
        step, *_ = np.linalg.lstsq(jacobian, -residual, rcond=None)
        centre = centre + step
        if np.linalg.norm(step) < 1e-7:
            break
    return centre


def fit_sphere_msac(
    points: FloatArray,
    radius: float,
    *,
    threshold_m: float = 0.005,
    radius_tolerance: float = 0.2,
    iterations: int = 300,
    rng: np.random.Generator | None = None,
) -> SphereFit | None:
    """Centre of a sphere of known `radius` among `points` (N, 3), robust to outliers.

    MSAC: candidate spheres through 4 points whose radius is within `radius_tolerance`
    (relative) of the known one are scored by the truncated squared residual; the best is
    refined on its inliers with the radius fixed. The 4 points are drawn near each other
    (a random point and 3 of its neighbours within the sphere's diameter, NAPSAC-style):
    when the sphere is a small part of the cloud, uniform draws almost never hit it 4 times.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 4:
        return None
    rng = rng or np.random.default_rng(0)
    tree = cKDTree(points)
    best_cost, best_centre = np.inf, None
    cap = threshold_m**2
    for _ in range(iterations):
        seed = int(rng.integers(len(points)))
        near = tree.query_ball_point(points[seed], 2.0 * radius)
        if len(near) < 4:
            continue
        others = rng.choice(len(near), 3, replace=False)
        sample = np.vstack([points[seed], points[np.asarray(near)[others]]])
        candidate = _sphere_through(sample)
        if candidate is None or abs(candidate[1] - radius) > radius_tolerance * radius:
            continue
        centre = candidate[0]
        residual = np.linalg.norm(points - centre, axis=1) - radius
        cost = np.minimum(residual**2, cap).sum()
        if cost < best_cost:
            best_cost, best_centre = cost, centre
    if best_centre is None:
        return None
    inliers = np.abs(np.linalg.norm(points - best_centre, axis=1) - radius) < threshold_m
    centre = _refine(points[inliers], best_centre, radius)
    residual = np.linalg.norm(points[inliers] - centre, axis=1) - radius
    return SphereFit(centre, inliers, float(np.sqrt(np.mean(residual**2))))


def rigid_fit(source: FloatArray, target: FloatArray) -> FloatArray:
    """The 4x4 rigid transform T minimising sum |T source_i - target_i|^2 (Kabsch)."""
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.shape != target.shape or len(source) < 3:
        raise ValueError("need at least 3 corresponding points of equal shape")
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    h = (source - source_mean).T @ (target - target_mean)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))  # no reflection
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = target_mean - rotation @ source_mean
    return transform


@dataclass(frozen=True)
class CameraCalibration:
    pose_cell_from_camera: FloatArray
    mean_error_m: float
    errors_m: FloatArray


def calibrate_camera(centres_camera: FloatArray, tcp_cell: FloatArray) -> CameraCalibration:
    """Camera pose from sphere centres seen by the camera and the TCP positions of the robot."""
    pose = rigid_fit(centres_camera, tcp_cell)
    mapped = np.asarray(centres_camera) @ pose[:3, :3].T + pose[:3, 3]
    errors = np.linalg.norm(mapped - np.asarray(tcp_cell), axis=1)
    return CameraCalibration(pose, float(errors.mean()), errors)


def sphere_candidates(
    points_camera: FloatArray,
    radius: float,
    expected_centre: FloatArray,
    *,
    search_m: float,
    count: int = 4,
    threshold_m: float = 0.006,
    min_points: int = 30,
) -> FloatArray:
    """Up to `count` centres (K, 3) of spheres of `radius` within `search_m` of where one is
    expected, best first: MSAC again on what the previous fits left over.

    The expected centre comes from a rough camera pose; the robot's own round links near the
    TCP make more than one candidate, and `solve_sphere_correspondences` picks among them.
    """
    points = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
    points = points[np.linalg.norm(points - expected_centre, axis=1) < search_m]
    centres = []
    while len(centres) < count and len(points) >= min_points:
        fit = fit_sphere_msac(points, radius, threshold_m=threshold_m)
        if fit is None or fit.inliers.sum() < min_points:
            break
        centres.append(fit.centre)
        points = points[np.linalg.norm(points - fit.centre, axis=1) > radius + threshold_m]
    return np.array(centres).reshape(-1, 3)


def solve_sphere_correspondences(
    candidates: list[FloatArray],
    tcp_cell: FloatArray,
    *,
    inlier_m: float = 0.02,
    iterations: int = 500,
    rng: np.random.Generator | None = None,
) -> tuple[CameraCalibration, NDArray[np.intp]]:
    """Which candidate of each pose is the TCP sphere: RANSAC over poses on the camera pose.

    Three poses with one candidate each give a rigid pose; the pose that maps the most
    poses' best candidates within `inlier_m` of their TCP wins, refined on those. Returns the
    calibration and the chosen candidate per pose (-1: none fits).
    """
    rng = rng or np.random.default_rng(0)
    tcp_cell = np.asarray(tcp_cell, dtype=np.float64)
    usable = [i for i, c in enumerate(candidates) if len(c)]
    if len(usable) < 4:
        raise ValueError(f"a sphere was found in only {len(usable)} poses; need at least 4")
    best_choice, best_score = None, (-1, np.inf)
    for _ in range(iterations):
        trio = rng.choice(usable, 3, replace=False)
        source = np.array([candidates[i][rng.integers(len(candidates[i]))] for i in trio])
        try:
            pose = rigid_fit(source, tcp_cell[trio])
        except ValueError:
            continue
        choice, errors = _nearest_candidates(candidates, tcp_cell, pose)
        inliers = errors < inlier_m
        score = (int(inliers.sum()), float(errors[inliers].sum()))
        if score[0] > best_score[0] or (score[0] == best_score[0] and score[1] < best_score[1]):
            best_score, best_choice = score, np.where(inliers, choice, -1)
    chosen = [i for i in range(len(candidates)) if best_choice[i] >= 0]
    if len(chosen) < 4:
        raise ValueError(f"only {len(chosen)} poses agree on a camera pose; need at least 4")
    for _ in range(3):  # refit on the agreeing poses, then re-pick with the refined pose
        centres = np.array([candidates[i][best_choice[i]] for i in chosen])
        calibration = calibrate_camera(centres, tcp_cell[chosen])
        pose = calibration.pose_cell_from_camera
        choice, errors = _nearest_candidates(candidates, tcp_cell, pose)
        agreeing = np.where(errors < inlier_m, choice, -1)
        if np.count_nonzero(agreeing >= 0) < 4:
            break
        best_choice = agreeing
        chosen = [i for i in range(len(candidates)) if best_choice[i] >= 0]
    return calibration, best_choice


def _nearest_candidates(candidates, tcp_cell, pose) -> tuple[NDArray[np.intp], FloatArray]:
    choice = np.full(len(candidates), -1)
    errors = np.full(len(candidates), np.inf)
    for i, centres in enumerate(candidates):
        if len(centres):
            distance = np.linalg.norm(centres @ pose[:3, :3].T + pose[:3, 3] - tcp_cell[i], axis=1)
            choice[i], errors[i] = int(distance.argmin()), float(distance.min())
    return choice, errors


def hot_spots(
    temperature_c: NDArray[np.floating], threshold_c: float, *, min_pixels: int = 4
) -> FloatArray:
    """Centroids (K, 2) in pixels (column, row) of the connected regions above `threshold_c`.

    Each centroid is weighted by the excess temperature, which pulls it to the sphere's
    hottest, most frontal part; regions smaller than `min_pixels` are noise and dropped.
    """
    image = np.nan_to_num(np.asarray(temperature_c, dtype=np.float64), nan=-np.inf)
    hot = image > threshold_c
    labels, count = ndimage.label(hot)
    if count == 0:
        return np.zeros((0, 2))
    index = np.arange(1, count + 1)
    sizes = ndimage.sum_labels(hot, labels, index)
    weights = np.where(hot, image - threshold_c, 0.0)
    centres = np.array(ndimage.center_of_mass(weights, labels, index)).reshape(-1, 2)
    return centres[sizes >= min_pixels][:, ::-1].copy()


def match_points(predicted: FloatArray, observed: FloatArray, max_distance: float) -> list:
    """Pairs (i, j) of predicted and observed points, one-to-one, closest overall first.

    Optimal assignment on the distances; pairs further apart than `max_distance` are dropped.
    """
    if len(predicted) == 0 or len(observed) == 0:
        return []
    predicted = np.asarray(predicted, dtype=np.float64).reshape(len(predicted), -1)
    observed = np.asarray(observed, dtype=np.float64).reshape(len(observed), -1)
    cost = np.linalg.norm(predicted[:, None] - observed[None], axis=2)
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if cost[i, j] <= max_distance]


def camera_matrix(intrinsics: Intrinsics) -> FloatArray:
    return np.array(
        [[intrinsics.fx, 0.0, intrinsics.cx], [0.0, intrinsics.fy, intrinsics.cy], [0, 0, 1]]
    )


def project_camera(points_camera: FloatArray, intrinsics: Intrinsics) -> FloatArray:
    """Pinhole projection (N, 2) of points in a camera's optical frame."""
    p = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
    return np.column_stack(
        [intrinsics.fx * p[:, 0] / p[:, 2] + intrinsics.cx,
         intrinsics.fy * p[:, 1] / p[:, 2] + intrinsics.cy]
    )  # fmt: skip


@dataclass(frozen=True)
class ThermalCalibration:
    """The thermal camera's pose in the depth camera's frame, and how well it reprojects."""

    pose_depth_from_thermal: FloatArray
    mean_error_px: float
    errors_px: FloatArray


def calibrate_thermal(
    centres_depth: FloatArray,
    pixels_thermal: FloatArray,
    thermal: Intrinsics,
    initial_pose_depth_from_thermal: FloatArray | None = None,
    *,
    robust: bool = False,
    inlier_px: float = 3.0,
) -> ThermalCalibration:
    """Thermal pose from sphere centres (depth camera frame) and their thermal pixels (PnP).

    `robust`: RANSAC over the pairs first (a hot spot of two spheres merged in the image is a
    wrong pair), then Levenberg-Marquardt on the inliers; the errors are of every pair given.
    """
    object_points = np.asarray(centres_depth, dtype=np.float64).reshape(-1, 3)
    image_points = np.asarray(pixels_thermal, dtype=np.float64).reshape(-1, 2)
    if len(object_points) != len(image_points) or len(object_points) < 6:
        raise ValueError(
            f"need at least 6 sphere centres, each with its thermal pixel; got "
            f"{len(object_points)} and {len(image_points)}"
        )
    k = camera_matrix(thermal)
    guess = initial_pose_depth_from_thermal is not None
    rvec, tvec = np.zeros((3, 1)), np.zeros((3, 1))
    if guess:
        thermal_from_depth = np.linalg.inv(initial_pose_depth_from_thermal)
        rvec = cv2.Rodrigues(thermal_from_depth[:3, :3])[0]
        tvec = thermal_from_depth[:3, 3].reshape(3, 1).copy()
    use = np.arange(len(object_points))
    if robust:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            object_points, image_points, k, None, rvec, tvec, useExtrinsicGuess=guess,
            reprojectionError=inlier_px, iterationsCount=500,
        )  # fmt: skip
        if not ok or inliers is None or len(inliers) < 6:
            raise ValueError("PnP RANSAC found no pose that 6 sphere pairs agree on")
        use, guess = inliers.ravel(), True
    ok, rvec, tvec = cv2.solvePnP(
        object_points[use], image_points[use], k, None, rvec, tvec,
        useExtrinsicGuess=guess, flags=cv2.SOLVEPNP_ITERATIVE,
    )  # fmt: skip
    if not ok:
        raise ValueError("PnP found no pose for these correspondences")
    thermal_from_depth = np.eye(4)
    thermal_from_depth[:3, :3] = cv2.Rodrigues(rvec)[0]
    thermal_from_depth[:3, 3] = np.ravel(tvec)
    in_thermal = object_points @ thermal_from_depth[:3, :3].T + thermal_from_depth[:3, 3]
    errors = np.linalg.norm(project_camera(in_thermal, thermal) - image_points, axis=1)
    return ThermalCalibration(np.linalg.inv(thermal_from_depth), float(errors.mean()), errors)


def pose_error(estimate: FloatArray, truth: FloatArray) -> tuple[float, float]:
    """Translation (m) and rotation (degrees) between two 4x4 poses."""
    translation = float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]))
    relative = estimate[:3, :3].T @ truth[:3, :3]
    cosine = np.clip((np.trace(relative) - 1.0) / 2.0, -1.0, 1.0)
    return translation, float(np.degrees(np.arccos(cosine)))
