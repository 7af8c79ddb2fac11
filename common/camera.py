"""Pinhole camera intrinsics, one description for whoever renders through a camera (the
simulator) and whoever turns its pixels back into rays (sensor fusion, calibration).

Pixel (u, v) is column u, row v, with its centre at integer coordinates, so the principal
point of a centred sensor is ((width - 1) / 2, (height - 1) / 2). No lens distortion: the
simulator renders ideal optics and real frames are expected rectified.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]


class Intrinsics(Protocol):
    """The six pinhole fields of a `CameraInfo` message (or of any camera description)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise ValueError("CameraIntrinsics: sizes and focal lengths must be positive")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
        """Square-pixel intrinsics with the given horizontal field of view, centred."""
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def from_camera_info(cls, info: Intrinsics) -> CameraIntrinsics:
        """From a `CameraInfo` message (or any object with the same six fields)."""
        return cls(
            int(info.width), int(info.height),
            float(info.fx), float(info.fy), float(info.cx), float(info.cy),
        )  # fmt: skip

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (height, width), the numpy order."""
        return (self.height, self.width)

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Full horizontal and vertical field of view in degrees."""
        return (
            math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx))),
            math.degrees(2.0 * math.atan(self.height / (2.0 * self.fy))),
        )

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def ray_factors(self) -> tuple[F32, F32]:
        """Read-only (x/z per column (W,), y/z per row (H,)), cached per intrinsics.

        The pinhole ray of pixel (u, v) is (rx[u], ry[v], 1): separable, so two vectors hold
        every pixel's ray factors at a fraction of an (H, W, 3) image's memory traffic.
        """
        return _ray_factors(self)


@lru_cache(maxsize=16)
def _ray_factors(intrinsics: CameraIntrinsics) -> tuple[F32, F32]:
    rx = ((np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx).astype(np.float32)
    ry = ((np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy).astype(np.float32)
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry
