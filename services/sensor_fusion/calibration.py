"""Extrinsic calibration of a depth camera to the robot (Costanzo et al.): pure parts.

Consumes, per robot pose, the depth points of a sphere held at the robot's TCP (camera
frame) and the TCP position the robot reports (cell frame); produces the sphere centres
found with MSAC under a known-radius constraint, the camera pose in the cell frame that best
maps the found centres onto the TCP positions (least squares, Kabsch), and the mean
positioning error of that pose (the paper: 0.015 m for a Kinect, 0.042 m for a RealSense).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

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

    MSAC: candidate spheres through 4 random points whose radius is within
    `radius_tolerance` (relative) of the known one are scored by the truncated squared
    residual; the best is refined on its inliers with the radius fixed.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 4:
        return None
    rng = rng or np.random.default_rng(0)
    best_cost, best_centre = np.inf, None
    cap = threshold_m**2
    for _ in range(iterations):
        candidate = _sphere_through(points[rng.choice(len(points), 4, replace=False)])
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
