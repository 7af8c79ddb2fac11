"""Human validation of clusters (Costanzo et al.): is a cluster a person?

Consumes a cluster's points (cell frame), the person boxes a detector found in the fused
image of a camera (pixel rectangles) and that camera's calibration; produces the fraction of
the cluster's points that project inside a person box, and a verdict when that fraction
reaches the threshold (70 % by default).

Verdicts are carried on tracked cluster ids by `VerdictBook`, because the detector runs
asynchronously at whatever rate it sustains and must never sit in the safety path: a cluster
is a person unless a verdict has positively shown otherwise (DESIGN.md invariant 2), and a
verdict is only trusted while it is recent.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from services.sensor_fusion.fusion import Pinhole, project

Label = Literal["person", "not_person", "unverified"]


@dataclass(frozen=True)
class PersonBox:
    """A detection in pixels: columns [left, right), rows [top, bottom), with a score."""

    left: float
    top: float
    right: float
    bottom: float
    score: float = 1.0


def fraction_in_person_boxes(
    points: NDArray[np.floating], boxes: list[PersonBox], camera: Pinhole
) -> float | None:
    """Share of the points the camera sees that fall inside some box; None if it sees none."""
    col, row, _, inside = project(points, camera)
    if not inside.any():
        return None
    col, row = col[inside], row[inside]
    hit = np.zeros(len(col), dtype=bool)
    for box in boxes:
        hit |= (col >= box.left) & (col < box.right) & (row >= box.top) & (row < box.bottom)
    return float(hit.mean())


@dataclass
class _Verdict:
    label: Label
    confidence: float
    time_s: float


class VerdictBook:
    """The latest detector verdict of each tracked cluster id, expiring after `max_age_s`."""

    def __init__(self, threshold: float = 0.7, max_age_s: float = 2.0) -> None:
        if not 0.0 < threshold <= 1.0:
            raise ValueError(f"threshold must lie in (0, 1], got {threshold}")
        self._threshold = threshold
        self._max_age_s = max_age_s
        self._verdicts: dict[int, _Verdict] = {}
        # The detector thread records while the frame loop reads and forgets.
        self._lock = threading.Lock()

    def record(self, cluster_id: int, fraction: float | None, time_s: float) -> None:
        """A detector result for a cluster; a cluster the camera did not see gets none."""
        if fraction is None:
            return
        label: Label = "person" if fraction >= self._threshold else "not_person"
        with self._lock:
            self._verdicts[cluster_id] = _Verdict(label, fraction, time_s)

    def label(self, cluster_id: int, now_s: float) -> tuple[Label, float]:
        """(label, share in person boxes); without a recent verdict, 'unverified' (a person)."""
        with self._lock:
            verdict = self._verdicts.get(cluster_id)
        if verdict is None or now_s - verdict.time_s > self._max_age_s:
            return "unverified", 0.0
        return verdict.label, verdict.confidence

    def is_person(self, cluster_id: int, now_s: float) -> bool:
        return self.label(cluster_id, now_s)[0] != "not_person"

    def forget(self, live_ids: set[int]) -> None:
        """Drop the verdicts of clusters the tracker has retired."""
        with self._lock:
            for cluster_id in set(self._verdicts) - live_ids:
                del self._verdicts[cluster_id]
