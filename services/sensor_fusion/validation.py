"""Human validation of clusters (Costanzo et al.): is a cluster a person?

Consumes a cluster's points (cell frame), the person boxes a detector found in the fused
image of a camera (pixel rectangles) and that camera's calibration; produces the fraction of
the cluster's points that project inside a person box, and a verdict when that fraction
reaches the threshold (70 % by default). A box is a slice of the camera's view, not the whole
frustum behind it: `with_depth_extent` bounds it at the person's depth plus a margin, so that
a coat rack standing behind a worker does not inherit the worker's box.

Verdicts are carried on tracked cluster ids by `VerdictBook`, because the detector runs
asynchronously at whatever rate it sustains and must never sit in the safety path: a cluster
is a person unless a verdict has positively shown otherwise (DESIGN.md invariant 2), and a
verdict is only trusted while it is recent.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from services.sensor_fusion.fusion import Pinhole, project
from services.sensor_fusion.segmentation import voxel_keys

Label = Literal["person", "not_person", "unverified"]


@dataclass(frozen=True)
class PersonBox:
    """A detection in pixels: columns [left, right), rows [top, bottom), with a score; points
    further than `far_m` along the camera's axis are behind the person, outside the box."""

    left: float
    top: float
    right: float
    bottom: float
    score: float = 1.0
    far_m: float = np.inf


def with_depth_extent(
    boxes: list[PersonBox], registered_depth_m: NDArray[np.floating], margin_m: float = 0.8
) -> list[PersonBox]:
    """Each box bounded at the person's near surface plus `margin_m`.

    The near surface is a low percentile of the depths in the box's central part, which the
    person fills; the margin covers the body's depth and a reaching arm. Where the depth has
    no reading, the box stays unbounded: a cluster counts as a person rather than not.
    """
    bounded = []
    height, width = registered_depth_m.shape
    for box in boxes:
        cols = slice(int(max(box.left + 0.25 * (box.right - box.left), 0)),
                     int(min(box.right - 0.25 * (box.right - box.left), width)))  # fmt: skip
        rows = slice(int(max(box.top + 0.2 * (box.bottom - box.top), 0)),
                     int(min(box.bottom - 0.2 * (box.bottom - box.top), height)))  # fmt: skip
        depths = registered_depth_m[rows, cols]
        depths = depths[np.isfinite(depths) & (depths > 0)]
        far = float(np.percentile(depths, 30)) + margin_m if len(depths) >= 20 else np.inf
        bounded.append(replace(box, far_m=far))
    return bounded


def shares_in_person_boxes(
    points: NDArray[np.floating], boxes: list[PersonBox], camera: Pinhole, confident_score: float
) -> tuple[float, float] | None:
    """(share in the boxes scoring at least `confident_score`, share in any box) of the points
    the camera sees, projected once; None if it sees none."""
    col, row, z, inside = project(points, camera)
    if not inside.any():
        return None
    col, row, z = col[inside], row[inside], z[inside]
    confident = np.zeros(len(col), dtype=bool)
    anywhere = np.zeros(len(col), dtype=bool)
    for box in boxes:
        hit = (
            (col >= box.left) & (col < box.right) & (row >= box.top) & (row < box.bottom)
            & (z <= box.far_m)
        )  # fmt: skip
        anywhere |= hit
        if box.score >= confident_score:
            confident |= hit
    return float(confident.mean()), float(anywhere.mean())


FOOTPRINT_VOXEL_M = 0.05
_NEIGHBOURS = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)


def _voxel_cells(points: NDArray[np.floating]) -> NDArray[np.int64]:
    """The `FOOTPRINT_VOXEL_M` voxel (N, 3) of each point."""
    return np.floor(np.asarray(points, dtype=np.float64) / FOOTPRINT_VOXEL_M).astype(np.int64)


@dataclass(frozen=True)
class Footprint:
    """Where a cluster was when it was checked: its voxels and their neighbours (so that the
    noise at its edges is not new), and its size."""

    points: int
    near: NDArray[np.int64] | None  # sorted packed voxel keys; None: only the size is known

    @classmethod
    def of(cls, points: NDArray[np.floating] | int) -> Footprint:
        if isinstance(points, int | np.integer):
            return cls(int(points), None)
        cells = np.unique(_voxel_cells(points), axis=0)
        around = (cells[:, None, :] + _NEIGHBOURS[None, :, :]).reshape(-1, 3)
        return cls(len(points), np.unique(voxel_keys(around.T)))

    def new_voxels(self, points: NDArray[np.floating] | int) -> int:
        """Voxels of `points` more than one voxel from this footprint (0 without voxels)."""
        if self.near is None or isinstance(points, int | np.integer) or not len(points):
            return 0
        keys = np.unique(voxel_keys(_voxel_cells(points).T))  # every frame: 1-D, not rows
        return int(np.count_nonzero(~np.isin(keys, self.near, assume_unique=True)))


@dataclass
class _Verdict:
    label: Label
    confidence: float
    time_s: float
    footprint: Footprint  # the cluster when checked
    misses: int  # consecutive checks that found it outside every person box


class VerdictBook:
    """The latest detector verdict of each tracked cluster id, expiring after `max_age_s`.

    The verdicts lean towards "person" (DESIGN.md invariant 2): one check inside a person box
    makes a person at once, but "not_person" takes `confirmations` checks in a row outside
    every box, so a single missed detection never hides a worker, and a cluster once found a
    person is never demoted while it is tracked (a worker bent over the table beside the
    robot can go undetected for several checks running); a check that finds the cluster in
    a box the detector drew but doubted (scored below its confidence) is no miss, and ends a
    "not_person" verdict: the detector's doubt is not evidence that nobody is there
    (closed-loop seed 140: a worker it scored 0.2-0.47 for seconds running was turned down);
    and a cluster that has grown since its check, or reaches where it was not (something
    joined it: a worker stepping up to the mannequin, or in front of it, hiding it), is
    unverified again, whatever its old verdict, and its next check starts afresh. A check
    whose confident boxes cover part of a cluster (`part_threshold`, under the 70 %) is no
    miss either: a worker merged with a decoy into one cluster is part of it.
    """

    def __init__(
        self,
        threshold: float = 0.7,
        max_age_s: float = 2.0,
        confirmations: int = 3,
        growth: float = 1.3,
        part_threshold: float = 0.3,
        new_voxels: int = 3,
    ) -> None:
        if not 0.0 < threshold <= 1.0 or not 0.0 < part_threshold <= threshold:
            raise ValueError("need 0 < part_threshold <= threshold <= 1")
        if confirmations < 1 or growth < 1.0 or new_voxels < 0:
            raise ValueError("confirmations must be >= 1, growth >= 1, new_voxels >= 0")
        self._threshold = threshold
        self._part_threshold = part_threshold
        self._max_age_s = max_age_s
        self.confirmations = confirmations
        self._growth = growth
        self._new_voxels = new_voxels
        self._verdicts: dict[int, _Verdict] = {}
        # The detector thread records while the frame loop reads and forgets.
        self._lock = threading.Lock()

    def record(
        self,
        cluster_id: int,
        fraction: float | None,
        time_s: float,
        points: NDArray[np.floating] | int = 0,
        fraction_doubted: float | None = None,
    ) -> None:
        """A detector result for a cluster (its points, or only their count): `fraction` of
        them in boxes the detector is confident of, `fraction_doubted` in any box it drew,
        however low its score (None: only the confident ones were drawn). One the camera
        did not see gets none."""
        if fraction is None:
            return
        doubted = fraction if fraction_doubted is None else max(fraction, fraction_doubted)
        part = fraction >= self._part_threshold or doubted >= self._threshold
        with self._lock:
            previous = self._verdicts.get(cluster_id)
            if previous is not None and self._changed(previous, points):
                previous = None  # another thing than the one checked before
            label, misses = self._next(previous, fraction >= self._threshold, part)
            self._verdicts[cluster_id] = _Verdict(label, fraction, time_s,
                                                  Footprint.of(points), misses)  # fmt: skip

    def _changed(self, verdict: _Verdict, points: NDArray[np.floating] | int) -> bool:
        """Whether the cluster has grown or reached where it was not since its check."""
        count = points if isinstance(points, int | np.integer) else len(points)
        if count > self._growth * verdict.footprint.points + 20:
            return True
        return verdict.footprint.new_voxels(points) > self._new_voxels

    def _next(self, previous: _Verdict | None, confident: bool, part: bool) -> tuple[Label, int]:
        """(label, consecutive misses) after a check that found the cluster in a confident
        box, partly in one or wholly in a doubted one, or in neither (a miss)."""
        was_person = previous is not None and previous.label == "person"
        if confident:
            return "person", 0
        if part:
            return ("person" if was_person else "unverified"), 0
        misses = (previous.misses if previous is not None else 0) + 1
        if was_person:  # misses never make a worker a decoy
            return "person", misses
        if misses >= self.confirmations:
            return "not_person", misses
        # Not yet confirmed: it stays what it was.
        return (previous.label if previous is not None else "unverified"), misses

    def label(
        self, cluster_id: int, now_s: float, points: NDArray[np.floating] | int = 0
    ) -> tuple[Label, float]:
        """(label, share in person boxes) of a cluster (its points, or only their count);
        without a recent verdict on it as it is now, 'unverified' (a person)."""
        with self._lock:
            verdict = self._verdicts.get(cluster_id)
        # A verdict from the future is from before a clock step back: no longer recent.
        if verdict is None or not 0.0 <= now_s - verdict.time_s <= self._max_age_s:
            return "unverified", 0.0
        # Only a decoy's verdict needs the cluster unchanged: change makes no person a decoy.
        if verdict.label == "not_person" and self._changed(verdict, points):
            return "unverified", 0.0
        return verdict.label, verdict.confidence

    def is_person(self, cluster_id: int, now_s: float, points: NDArray | int = 0) -> bool:
        return self.label(cluster_id, now_s, points)[0] != "not_person"

    def forget(self, live_ids: set[int]) -> None:
        """Drop the verdicts of clusters the tracker has retired."""
        with self._lock:
            for cluster_id in set(self._verdicts) - live_ids:
                del self._verdicts[cluster_id]
