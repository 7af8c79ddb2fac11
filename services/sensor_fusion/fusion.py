"""Depth + thermal fusion (Costanzo et al.): registration, RGB-MA images, point temperatures.

Consumes depth frames (millimetres), thermal frames (degrees Celsius) and the two cameras'
calibration (anything with the `CameraInfo` fields: width, height, fx, fy, cx, cy,
pose_cell_from_camera); produces

- `register_depth_to_thermal`: the depth seen from the thermal camera, one value per thermal
  pixel (the paper's 382x288 map), by projecting every depth reading into the thermal image
  and keeping the nearest where several land on one pixel;
- `rgb_ma`: the fused 8-bit image the detector is trained on, R = temperature normalised over
  [30, 40] C, G = depth normalised over [0.5, 6] m, B = 0;
- `temperatures_at`: the temperature of cell-frame points (the thermal point cloud), NaN for
  points the thermal camera does not see;
- `sees_point`: whether a depth camera sees a point itself, not something nearer in front of
  it (beside the thermal camera: whether a reading there is of the point).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import minimum_filter

from common.camera import Intrinsics

THERMAL_WINDOW_C = (30.0, 40.0)
DEPTH_WINDOW_M = (0.5, 6.0)


class Pinhole(Intrinsics, Protocol):
    """Intrinsics and the camera's pose in the cell frame, as a `CameraInfo` carries them."""

    pose_cell_from_camera: NDArray[np.float64]


def _rays(camera: Pinhole) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    u = (np.arange(camera.width) - camera.cx) / camera.fx
    v = (np.arange(camera.height) - camera.cy) / camera.fy
    return u[None, :], v[:, None]


def depth_points_cell(depth_mm: NDArray[np.uint16], camera: Pinhole) -> NDArray[np.float64]:
    """Every valid depth reading as a cell-frame point (N, 3)."""
    z = depth_mm.astype(np.float64) / 1000.0
    u, v = _rays(camera)
    valid = z > 0
    optical = np.stack([(u * z)[valid], (v * z)[valid], z[valid]], axis=1)
    pose = np.asarray(camera.pose_cell_from_camera, dtype=np.float64)
    return optical @ pose[:3, :3].T + pose[:3, 3]


def project(points_cell: NDArray[np.floating], camera: Pinhole):
    """Pixel columns, rows (int) and depth along the optical axis of cell points; `inside` marks
    the points in front of the camera and within its image."""
    pose = np.asarray(camera.pose_cell_from_camera, dtype=np.float64)
    optical = (np.asarray(points_cell, dtype=np.float64) - pose[:3, 3]) @ pose[:3, :3]
    z = optical[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.round(camera.fx * optical[:, 0] / z + camera.cx)
        row = np.round(camera.fy * optical[:, 1] / z + camera.cy)
    inside = (z > 0) & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    return (
        np.where(inside, col, 0).astype(np.intp),
        np.where(inside, row, 0).astype(np.intp),
        z,
        inside,
    )


def register_depth_to_thermal(
    depth_mm: NDArray[np.uint16], depth_camera: Pinhole, thermal_camera: Pinhole
) -> NDArray[np.float32]:
    """Depth (m, along the thermal camera's axis) per thermal pixel; 0 where none projects."""
    col, row, z, inside = project(depth_points_cell(depth_mm, depth_camera), thermal_camera)
    registered = np.full((thermal_camera.height, thermal_camera.width), np.inf)
    np.minimum.at(registered, (row[inside], col[inside]), z[inside])
    # The thermal camera resolves finer than the depth camera: the projected readings leave
    # one-pixel holes, filled from the nearest reading around them.
    holes = np.isinf(registered)
    registered[holes] = minimum_filter(registered, size=3)[holes]
    registered[np.isinf(registered)] = 0.0
    return registered.astype(np.float32)


def _normalised(values: NDArray[np.floating], window: tuple[float, float]) -> NDArray[np.uint8]:
    low, high = window
    scaled = (np.asarray(values, dtype=np.float32) - low) * (255.0 / (high - low))
    return np.clip(np.nan_to_num(scaled, nan=0.0), 0, 255).astype(np.uint8)


def rgb_ma(temperature_c: NDArray[np.floating], depth_m: NDArray[np.floating]) -> NDArray[np.uint8]:
    """The RGB-MA image (H, W, 3): R thermal over [30, 40] C, G depth over [0.5, 6] m, B 0.

    Pixels without a depth reading (0) get G = 0, like depth nearer than the window.
    """
    if temperature_c.shape != depth_m.shape:
        raise ValueError(f"thermal {temperature_c.shape} and depth {depth_m.shape} differ")
    image = np.zeros((*temperature_c.shape, 3), dtype=np.uint8)
    image[..., 0] = _normalised(temperature_c, THERMAL_WINDOW_C)
    image[..., 1] = _normalised(depth_m, DEPTH_WINDOW_M)
    return image


def temperatures_at(
    points_cell: NDArray[np.floating],
    temperature_c: NDArray[np.floating],
    thermal_camera: Pinhole,
    registered_depth_m: NDArray[np.floating] | None = None,
    occlusion_tolerance_m: float = 0.05,
) -> NDArray[np.float32]:
    """Temperature at each point; NaN outside the thermal view or, given the registered depth,
    where something nearer hides the point from the thermal camera."""
    if temperature_c.shape != (thermal_camera.height, thermal_camera.width):
        # Indexed as the intrinsics say, another image would give another spot's reading.
        raise ValueError(f"a thermal image of shape {temperature_c.shape} under intrinsics "
                         f"of {thermal_camera.width}x{thermal_camera.height}")  # fmt: skip
    col, row, z, inside = project(points_cell, thermal_camera)
    out = np.full(len(col), np.nan, dtype=np.float32)
    seen = inside.copy()
    if registered_depth_m is not None:
        nearest = registered_depth_m[row, col]
        seen &= (nearest <= 0) | (z <= nearest + occlusion_tolerance_m)
    out[seen] = temperature_c[row[seen], col[seen]]
    return out


def sees_point(
    point_cell: NDArray[np.floating],
    depth_mm: NDArray[np.uint16],
    camera: Pinhole,
    tolerance_m: float = 0.05,
) -> bool:
    """Whether the camera's reading where the point projects is the point (not nearer than
    it by more than the tolerance); outside its view or without a reading, it is not seen."""
    col, row, z, inside = project(np.reshape(point_cell, (1, 3)), camera)
    if not inside[0]:
        return False
    reading_m = float(depth_mm[row[0], col[0]]) / 1000.0
    return reading_m > 0.0 and reading_m >= z[0] - tolerance_m
