"""Pinhole camera models and the default camera rig of the simulated workcell.

Pixel (u, v) is column u, row v, with its centre at integer coordinates, so the principal
point of a centred sensor is ((width - 1) / 2, (height - 1) / 2). Rays are stored with a unit
optical-z component: a ray parameter t is then directly the depth along the optical axis,
which is what depth cameras report.

The rig (see `default_camera_rig`):

- ``kinect``: Kinect v2-like ToF camera at the front-left of the cell looking at the shared
  area, the worker station and both decoys;
- ``realsense``: D435-like stereo camera 1.2 m above the parts boxes looking straight down;
- ``thermal``: Optris PI 450-like camera 0.08 m to the right of the kinect, same orientation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.camera import CameraIntrinsics
from common.geometry import FloatArray, invert_transform, look_at, make_transform

CameraKind = Literal["depth", "thermal"]


@dataclass(frozen=True)
class DepthNoise:
    """Depth error model: sigma(z) = sigma_const_m + sigma_quad_per_m * z**2 (metres).

    Pixels whose depth jumps by more than `edge_jump_m` against a 4-neighbour lose their
    farther side (a one-pixel band of mixed/flying pixels, reported as 0), and a fraction
    `dropout` of all pixels is lost at random.
    """

    sigma_const_m: float
    sigma_quad_per_m: float
    edge_jump_m: float = 0.04
    dropout: float = 0.002

    def sigma_m(self, depth_m: ArrayLike) -> FloatArray:
        """Standard deviation of the depth error at the given depths."""
        z = np.asarray(depth_m, dtype=np.float64)
        return self.sigma_const_m + self.sigma_quad_per_m * z * z


@dataclass(frozen=True)
class ThermalNoise:
    """Thermal image model: white noise of `sigma_c` and `ambient_c` where no object is hit."""

    sigma_c: float = 0.05
    ambient_c: float = 22.0


@dataclass(frozen=True, eq=False)
class CameraSpec:
    """One simulated camera: intrinsics, pose (camera-to-cell, optical frame), range, noise."""

    camera_id: str
    kind: CameraKind
    intrinsics: CameraIntrinsics
    pose_cell_from_camera: FloatArray
    min_range_m: float
    max_range_m: float
    rate_hz: float
    noise: DepthNoise | ThermalNoise

    def __post_init__(self) -> None:
        pose = np.array(self.pose_cell_from_camera, dtype=np.float64, copy=True)
        if pose.shape != (4, 4):
            raise ValueError(f"CameraSpec {self.camera_id}: pose must be 4x4")
        pose.setflags(write=False)
        object.__setattr__(self, "pose_cell_from_camera", pose)
        expected = DepthNoise if self.kind == "depth" else ThermalNoise
        if not isinstance(self.noise, expected):
            raise ValueError(f"CameraSpec {self.camera_id}: {self.kind} needs {expected.__name__}")
        if not 0.0 < self.min_range_m < self.max_range_m:
            raise ValueError(f"CameraSpec {self.camera_id}: need 0 < min_range < max_range")

    @cached_property
    def pose_camera_from_cell(self) -> FloatArray:
        """Cell-to-camera transform (the inverse of the pose)."""
        return invert_transform(self.pose_cell_from_camera)

    @property
    def position(self) -> FloatArray:
        """Optical centre in the cell frame."""
        return self.pose_cell_from_camera[:3, 3]

    def rays_camera(self) -> NDArray[np.float32]:
        """Per-pixel ray directions (H, W, 3) in the optical frame, optical z = 1 (cached)."""
        return pixel_rays(self.intrinsics)

    @cached_property
    def rays_cell(self) -> NDArray[np.float32]:
        """Per-pixel ray directions (H, W, 3) in the cell frame, scaled so depth = t."""
        rotation = self.pose_cell_from_camera[:3, :3].astype(np.float32)
        rays = self.rays_camera() @ rotation.T
        rays.setflags(write=False)
        return rays

    def project(self, points_cell: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Project cell points to pixel coordinates.

        Returns (uv (N, 2) in pixels, depth along the optical axis (N,)). Points behind the
        camera get depth <= 0 and uv NaN.
        """
        return project_points(self.intrinsics, self.pose_camera_from_cell, points_cell)

    def back_project(self, depth_m: ArrayLike) -> FloatArray:
        """Cell-frame points (H, W, 3) of a depth image in metres (0 or inf pixels give NaN)."""
        z = np.asarray(depth_m, dtype=np.float64)
        z = np.where((z > 0.0) & np.isfinite(z), z, np.nan)
        return self.position + z[..., None] * self.rays_cell


@lru_cache(maxsize=16)
def pixel_rays(intrinsics: CameraIntrinsics) -> NDArray[np.float32]:
    """Read-only per-pixel rays (H, W, 3) in the optical frame with z = 1, cached per model."""
    u = (np.arange(intrinsics.width, dtype=np.float64) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height, dtype=np.float64) - intrinsics.cy) / intrinsics.fy
    rays = np.empty((intrinsics.height, intrinsics.width, 3), dtype=np.float32)
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    rays.setflags(write=False)
    return rays


def project_points(
    intrinsics: CameraIntrinsics, camera_from_cell: ArrayLike, points_cell: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Pinhole projection of cell points: (uv (N, 2), optical depth (N,)); NaN uv behind."""
    t = np.asarray(camera_from_cell, dtype=np.float64)
    p = np.asarray(points_cell, dtype=np.float64).reshape(-1, 3) @ t[:3, :3].T + t[:3, 3]
    z = p[:, 2]
    in_front = z > 0.0
    safe_z = np.where(in_front, z, 1.0)
    uv = np.column_stack(
        (
            intrinsics.fx * p[:, 0] / safe_z + intrinsics.cx,
            intrinsics.fy * p[:, 1] / safe_z + intrinsics.cy,
        )
    )
    uv[~in_front] = np.nan
    return uv, z


# ---------------------------------------------------------------------------------------------
# The default rig
# ---------------------------------------------------------------------------------------------

# The kinect stands 2.6 m to the side of the robot: from there the thermal camera's 38 x 29 deg
# view beside it spans the robot, the boxes, the worker's face and both decoys, and the
# kinect's wider view holds them all within 4.5 m.
KINECT_EYE = (0.6, -2.6, 0.9)
KINECT_TARGET = (0.8, 0.0, 0.35)
THERMAL_OFFSET_RIGHT_M = 0.08
REALSENSE_EYE = (0.575, 0.0, 1.28)  # 1.2 m above the rims of the parts boxes (0.08 m high)


def kinect_camera() -> CameraSpec:
    """Kinect v2-like ToF camera: 512x424, f = 365 px (70.1 x 60.3 deg), 0.5-4.5 m, 30 Hz."""
    intrinsics = CameraIntrinsics(512, 424, 365.0, 365.0, 255.5, 211.5)
    return CameraSpec(
        camera_id="kinect",
        kind="depth",
        intrinsics=intrinsics,
        pose_cell_from_camera=look_at(KINECT_EYE, KINECT_TARGET),
        min_range_m=0.5,
        max_range_m=4.5,
        rate_hz=30.0,
        noise=DepthNoise(sigma_const_m=0.0015, sigma_quad_per_m=0.0015),
    )


def realsense_camera() -> CameraSpec:
    """D435-like stereo camera at 640x360 (87 x 56 deg), 0.3-3 m, looking straight down.

    The image's long axis runs along cell +x (image right = towards the worker) so that the
    robot base, the six boxes and the worker's reach all fit in one view. 640x360 rather than
    848x480 keeps the render budget; the noise reaches 2 % of depth at 2 m, quadratically.
    """
    return CameraSpec(
        camera_id="realsense",
        kind="depth",
        intrinsics=CameraIntrinsics.from_fov(640, 360, 87.0),
        pose_cell_from_camera=look_at(
            REALSENSE_EYE, (REALSENSE_EYE[0], REALSENSE_EYE[1], 0.0), up=(0.0, 1.0, 0.0)
        ),
        min_range_m=0.3,
        max_range_m=3.0,
        rate_hz=30.0,
        noise=DepthNoise(sigma_const_m=0.0005, sigma_quad_per_m=0.01),
    )


def thermal_camera(kinect: CameraSpec | None = None) -> CameraSpec:
    """Optris PI 450-like thermal camera, 382x288 (38 x 29 deg), rigidly beside the kinect."""
    base = kinect if kinect is not None else kinect_camera()
    # Offset along the kinect's own +x axis: the two optical axes stay parallel.
    beside = make_transform(np.eye(3), (THERMAL_OFFSET_RIGHT_M, 0.0, 0.0))
    return CameraSpec(
        camera_id="thermal",
        kind="thermal",
        intrinsics=CameraIntrinsics.from_fov(382, 288, 38.0),
        pose_cell_from_camera=base.pose_cell_from_camera @ beside,
        min_range_m=0.2,
        max_range_m=20.0,
        rate_hz=30.0,
        noise=ThermalNoise(sigma_c=0.05, ambient_c=22.0),
    )


def default_camera_rig() -> tuple[CameraSpec, ...]:
    """The cell's cameras in a fixed order: kinect, realsense, thermal."""
    kinect = kinect_camera()
    return (kinect, realsense_camera(), thermal_camera(kinect))
