"""A recorded session for training: the worker's points frame by frame, and the start marks.

Consumes what the predictor sees online (the points of every person-candidate cluster, with
the frames' capture stamps) and the worker's start marks (the time a reach starts and the
region the worker is reaching for); produces a file (`.npz`, arrays as arrays, the rest as a
JSON header) that `train` turns into a dataset. The region volumes travel with the recording,
so a recording made in another cell (or of motion capture with its own targets) labels itself.

Ground truth that only a simulator knows (the reach's true end, the hand keypoint) may be
stored for evaluation; training never reads it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from common.regions import region_bounds
from services.predictor import files

FORMAT = "hrc-reach-recording"
FORMAT_VERSION = 1


class RecordingError(ValueError):
    """A file that is not a reach recording this version can read."""


@dataclass(frozen=True)
class ReachMark:
    """The worker's mark: a reach to `region` starts at `start_s` (-1: a motion to no region,
    kept for evaluation). `end_s` is the true end where a simulator knows it."""

    start_s: float
    region: int
    end_s: float | None = None


RegionVolumes = dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]


def default_regions() -> RegionVolumes:
    """The six box regions of the default cell, lower and upper corners."""
    lower, upper = region_bounds()
    return {i: (lower[i], upper[i]) for i in range(len(lower))}


def regions_to_json(regions: RegionVolumes) -> dict[str, list[list[float]]]:
    return {str(k): [list(map(float, lo)), list(map(float, hi))] for k, (lo, hi) in regions.items()}


def regions_from_json(values: dict) -> RegionVolumes:
    regions = {}
    for key, (lo, hi) in values.items():
        lower, upper = np.array(lo, dtype=float), np.array(hi, dtype=float)
        if lower.shape != (3,) or upper.shape != (3,) or not np.all(lower <= upper):
            raise ValueError(f"region {key}: corners {lo}, {hi} are not a box")
        regions[int(key)] = (lower, upper)
    return regions


def enclosing_regions(many: list[RegionVolumes]) -> RegionVolumes:
    """Per region, the smallest box holding its volume in every one of `many` (recordings of
    one cell may place a region a little differently: the union errs towards the robot)."""
    merged: RegionVolumes = {}
    for regions in many:
        for key, (lower, upper) in regions.items():
            if key in merged:
                lower = np.minimum(merged[key][0], lower)
                upper = np.maximum(merged[key][1], upper)
            merged[key] = (np.asarray(lower, dtype=float), np.asarray(upper, dtype=float))
    return dict(sorted(merged.items()))


@dataclass
class Recording:
    stamps_s: NDArray[np.float64]  # (N,) capture stamps
    offsets: NDArray[np.int64]  # (N + 1,) points of frame i are points[offsets[i]:offsets[i+1]]
    points: NDArray[np.float32]  # (M, 3) cell frame, metres
    marks: tuple[ReachMark, ...] = ()
    regions: RegionVolumes = field(default_factory=default_regions)
    truth_hand: NDArray[np.float64] | None = None  # (N, 3) reaching hand, NaN when unknown
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.marks = tuple(sorted(self.marks, key=lambda m: m.start_s))  # labels need order
        n = len(self.stamps_s)
        if self.offsets.shape != (n + 1,) or self.offsets[0] != 0:
            raise RecordingError("offsets must be (frames + 1,) starting at 0")
        if np.any(np.diff(self.offsets) < 0) or self.offsets[-1] != len(self.points):
            raise RecordingError("offsets must be non-decreasing and end at the point count")
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise RecordingError("points must be (M, 3)")
        if self.truth_hand is not None and self.truth_hand.shape != (n, 3):
            raise RecordingError("truth_hand must be (frames, 3)")

    @property
    def n_frames(self) -> int:
        return len(self.stamps_s)

    def points_at(self, i: int) -> NDArray[np.float32]:
        return self.points[self.offsets[i] : self.offsets[i + 1]]

    def save(self, path: str | Path) -> Path:
        header = {
            "marks": [[m.start_s, m.region, m.end_s] for m in self.marks],
            "regions": regions_to_json(self.regions),
            "meta": self.meta,
        }
        arrays = {"stamps_s": self.stamps_s, "offsets": self.offsets, "points": self.points}
        if self.truth_hand is not None:
            arrays["truth_hand"] = self.truth_hand
        return files.write(path, FORMAT, FORMAT_VERSION, header, arrays)

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        header, data = files.read(path, FORMAT, FORMAT_VERSION, RecordingError, "reach recording")
        try:
            return cls(
                stamps_s=data["stamps_s"].astype(np.float64),
                offsets=data["offsets"].astype(np.int64),
                points=data["points"].astype(np.float32),
                marks=tuple(
                    ReachMark(float(s), int(r), None if e is None else float(e))
                    for s, r, e in header["marks"]
                ),
                regions=regions_from_json(header["regions"]),
                truth_hand=data.get("truth_hand"),
                meta=header.get("meta", {}),
            )
        except (KeyError, ValueError, TypeError) as exc:
            if isinstance(exc, RecordingError):
                raise
            raise RecordingError(f"{path}: cannot read a reach recording: {exc}") from exc


class RecordingBuilder:
    """Collects frames and marks as they arrive (from the bus or a simulator run)."""

    def __init__(self, regions: RegionVolumes | None = None, meta: dict | None = None) -> None:
        self.regions = regions if regions is not None else default_regions()
        self.meta = dict(meta or {})
        self._stamps: list[float] = []
        self._points: list[NDArray[np.float32]] = []
        self._truth: list[NDArray[np.float64]] = []
        self.marks: list[ReachMark] = []

    @property
    def n_frames(self) -> int:
        return len(self._stamps)

    def add_frame(self, stamp_s: float, points: NDArray, truth_hand: NDArray | None = None) -> None:
        self._stamps.append(float(stamp_s))
        self._points.append(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        hand = np.full(3, np.nan) if truth_hand is None else np.asarray(truth_hand, float)
        self._truth.append(hand)

    def add_mark(self, mark: ReachMark) -> None:
        self.marks.append(mark)

    def build(self) -> Recording:
        counts = [len(p) for p in self._points]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        points = np.vstack(self._points) if self._points else np.zeros((0, 3), np.float32)
        truth = np.array(self._truth).reshape(-1, 3)
        return Recording(
            stamps_s=np.array(self._stamps, dtype=np.float64),
            offsets=offsets,
            points=points,
            marks=tuple(self.marks),
            regions=self.regions,
            truth_hand=None if np.isnan(truth).all() else truth,
            meta=self.meta,
        )
