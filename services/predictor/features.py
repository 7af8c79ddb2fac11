"""F-PREMO features: voxel occupancy of the worker's points and its recent changes.

Consumes the worker's points (cell frame, metres) frame after frame; produces the feature
vector F(t) = [f(t); delta(0); ...; delta(k0)] with f(t) the binary occupancy of the voxels of
a cubic region of interest (1.0 m, 0.1 m voxels: 1000 values) and
delta(k) = f(t - k*kappa0) - f(t - k*kappa0 - kappa1), so every value is -1, 0 or 1. Voxel
index = (ix * n + iy) * n + iz with ix along the cell's x axis; F(t) is the blocks in the order
above, 1000 * (k0 + 2) values (4000 with the defaults).

The lags are counted in frames of the nominal frame period. A stream that skips (a stamp gap
longer than `max_gap_periods` frame periods) or goes backwards starts a new history, so a
feature never mixes frames from either side of a gap.

kappa0 = kappa1 = 3 frames (0.1 s at 30 Hz): our choice, as the paper's table is not to hand;
with k0 = 2 the features look 0.3 s back, about a quarter of a reach.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class FeatureConfig:
    roi_min_m: tuple[float, float, float] = (0.30, -0.50, -0.05)
    roi_size_m: float = 1.0
    voxel_m: float = 0.1
    k0: int = 2
    kappa0: int = 3  # frames between the deltas' later ends
    kappa1: int = 3  # frames each delta spans
    frame_period_s: float = 1.0 / 30.0
    max_gap_periods: float = 2.5

    def __post_init__(self) -> None:
        if self.voxel_m <= 0 or self.roi_size_m <= 0:
            raise ValueError("voxel and region of interest sizes must be positive")
        if self.k0 < 0 or self.kappa0 < 1 or self.kappa1 < 1:
            raise ValueError("k0 must be >= 0, kappa0 and kappa1 >= 1 frame")
        if abs(self.grid - self.roi_size_m / self.voxel_m) > 1e-6:
            raise ValueError("the region of interest must be a whole number of voxels")

    @property
    def grid(self) -> int:
        """Voxels along each edge of the region of interest."""
        return round(self.roi_size_m / self.voxel_m)

    @property
    def n_voxels(self) -> int:
        return self.grid**3

    @property
    def n_features(self) -> int:
        return self.n_voxels * (self.k0 + 2)

    @property
    def history_frames(self) -> int:
        """Frames F(t) looks at, t included."""
        return self.k0 * self.kappa0 + self.kappa1 + 1

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> FeatureConfig:
        known = set(cls.__dataclass_fields__)
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown feature settings: {sorted(unknown)}")
        fields = dict(values)
        if "roi_min_m" in fields:
            fields["roi_min_m"] = tuple(float(v) for v in fields["roi_min_m"])
        return cls(**fields)


def occupancy(points: NDArray, config: FeatureConfig) -> NDArray[np.int8]:
    """f(t): 1 for every voxel of the region of interest holding at least one point."""
    grid = np.zeros(config.n_voxels, dtype=np.int8)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    scaled = (points - np.asarray(config.roi_min_m)) / config.voxel_m
    # Comparing before the cast keeps points far outside (or NaN) from wrapping around.
    inside = np.all((scaled >= 0) & (scaled < config.grid), axis=1)
    cells = np.floor(scaled[inside]).astype(np.int64)
    n = config.grid
    grid[(cells[:, 0] * n + cells[:, 1]) * n + cells[:, 2]] = 1
    return grid


def feature_vector(history: list[NDArray[np.int8]], config: FeatureConfig) -> NDArray[np.int8]:
    """F(t) from occupancies newest first: history[j] is f(t - j frames)."""
    if len(history) < config.history_frames:
        raise ValueError(f"F(t) needs {config.history_frames} frames, got {len(history)}")
    blocks = [history[0]]
    for k in range(config.k0 + 1):
        later = k * config.kappa0
        blocks.append(history[later] - history[later + config.kappa1])
    return np.concatenate(blocks).astype(np.int8, copy=False)


class FeatureHistory:
    """The occupancies of the last frames of one unbroken stream."""

    def __init__(self, config: FeatureConfig) -> None:
        self.config = config
        self._frames: deque[NDArray[np.int8]] = deque(maxlen=config.history_frames)
        self._last_stamp_s: float | None = None
        self.gaps = 0  # streams broken by a gap or a stamp going backwards

    def reset(self) -> None:
        self._frames.clear()
        self._last_stamp_s = None

    def push(self, stamp_s: float, frame_occupancy: NDArray[np.int8]) -> NDArray[np.int8] | None:
        """Add f(t) at `stamp_s`; F(t) once the unbroken history is long enough, else None."""
        if self._last_stamp_s is not None:
            step = stamp_s - self._last_stamp_s
            if step <= 0 or step > self.config.max_gap_periods * self.config.frame_period_s:
                self.gaps += 1
                self._frames.clear()
        self._last_stamp_s = stamp_s
        self._frames.appendleft(frame_occupancy)
        if len(self._frames) < self.config.history_frames:
            return None
        return feature_vector(list(self._frames), self.config)
