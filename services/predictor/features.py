"""F-PREMO features: voxel occupancy of the worker's points and its recent changes.

Consumes the worker's points (cell frame, metres) frame after frame; produces the feature
vector F(t) = [f(t); delta(0); ...; delta(k0)] with f(t) the binary occupancy of the voxels of
a cubic region of interest (1.0 m, 0.1 m voxels: 1000 values) and
delta(k) = f(t - k*kappa0) - f(t - k*kappa0 - kappa1), so every value is -1, 0 or 1. Voxel
index = (ix * n + iy) * n + iz with ix along the cell's x axis; F(t) is the blocks in the order
above, 1000 * (k0 + 2) values (4000 with the defaults).

The lags are counted in frames of the nominal frame period and matched by stamp: f(t - j
frames) is the frame stamped nearest t - j periods, within one period and older than the
frame of the lag before, so a dropped frame (a loaded sensor fusion skips frame sets) is
stood in for by its neighbour instead of silencing the predictor. When no frame is that
close there is no F(t); a stream that stops for longer than `max_gap_periods` periods or goes
backwards starts a new history. So a feature never mixes frames from either side of a gap.

kappa0 = kappa1 = 6 frames (0.2 s at 30 Hz): our choice, as the paper's table is not to hand
(chosen among 0.1, 0.2 and 0.33 s on the training participants alone); with k0 = 2 the
features look 0.6 s back, about as long as a reach.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

LAG_TOLERANCE_PERIODS = 1.0


@dataclass(frozen=True)
class FeatureConfig:
    roi_min_m: tuple[float, float, float] = (0.30, -0.50, -0.05)
    roi_size_m: float = 1.0
    voxel_m: float = 0.1
    k0: int = 2
    # Frames between the deltas' later ends, and frames each delta spans: 0.2 s at 30 Hz,
    # chosen among 0.1, 0.2 and 0.33 s by holding out each UE ADL participant in turn.
    kappa0: int = 6
    kappa1: int = 6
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

    def occupancy_settings(self) -> dict:
        """The settings f(t) depends on (what a frame's occupancy was made with); the
        temporal ones (k0, kappa, the frame period) only combine frames."""
        return {"roi_min_m": list(self.roi_min_m), "roi_size_m": self.roi_size_m,
                "voxel_m": self.voxel_m}  # fmt: skip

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


def needed_lags(config: FeatureConfig) -> tuple[int, ...]:
    """The frame lags j whose f(t - j) enter F(t)."""
    lags = {0}
    for k in range(config.k0 + 1):
        lags |= {k * config.kappa0, k * config.kappa0 + config.kappa1}
    return tuple(sorted(lags))


def feature_vector(
    history: list[NDArray[np.int8] | None], config: FeatureConfig
) -> NDArray[np.int8]:
    """F(t) from occupancies newest first: history[j] is f(t - j frames) (None where F(t)
    does not need it)."""
    if len(history) < config.history_frames:
        raise ValueError(f"F(t) needs {config.history_frames} frames, got {len(history)}")
    blocks = [history[0]]
    for k in range(config.k0 + 1):
        later = k * config.kappa0
        blocks.append(history[later] - history[later + config.kappa1])
    return np.concatenate(blocks).astype(np.int8, copy=False)


class FeatureHistory:
    """The occupancies of the last frames of one stream, by stamp."""

    def __init__(self, config: FeatureConfig) -> None:
        self.config = config
        # Bounded: stamps that advance far slower than the frames come (a counter, a clock
        # in the wrong unit) would otherwise keep every frame.
        held = 4 * (config.history_frames + math.ceil(LAG_TOLERANCE_PERIODS))
        self._frames: deque[tuple[float, NDArray[np.int8]]] = deque(maxlen=held)
        self._lags = needed_lags(config)
        self.gaps = 0  # streams broken by a long gap or a stamp going backwards
        self.duplicates = 0  # frames of a capture already taken (another replica's)

    def reset(self) -> None:
        self._frames.clear()

    def push(self, stamp_s: float, frame_occupancy: NDArray[np.int8]) -> NDArray[np.int8] | None:
        """Add f(t) at `stamp_s`; F(t) when every frame it needs is there, else None (and
        for a frame of the capture before, which is dropped: another replica's)."""
        period = self.config.frame_period_s
        if self._frames:
            step = stamp_s - self._frames[-1][0]
            if step == 0:
                self.duplicates += 1
                return None
            if step < 0 or step > self.config.max_gap_periods * period:
                self.gaps += 1
                self.reset()
        self._frames.append((stamp_s, frame_occupancy))
        reach = self.config.history_frames - 1 + LAG_TOLERANCE_PERIODS
        oldest = stamp_s - reach * period - 1e-9
        while self._frames[0][0] < oldest:
            self._frames.popleft()
        history: list[NDArray[np.int8] | None] = [None] * self.config.history_frames
        newer = np.inf  # each lag's frame must be older than the one before
        for lag in self._lags:
            found = self._at(stamp_s - lag * period, period, newer)
            if found is None:
                return None
            newer, history[lag] = found
        return feature_vector(history, self.config)

    def _at(
        self, stamp_s: float, period: float, newer: float
    ) -> tuple[float, NDArray[np.int8]] | None:
        """The frame nearest `stamp_s`, within `LAG_TOLERANCE_PERIODS`, older than `newer`."""
        best = None
        for stamp, frame in self._frames:
            error = abs(stamp - stamp_s)
            near = error <= LAG_TOLERANCE_PERIODS * period + 1e-9
            if stamp < newer and near and (best is None or error < best[0]):
                best = (error, stamp, frame)
        return None if best is None else (best[1], best[2])
