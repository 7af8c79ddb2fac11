"""Semi-automatic labels (F-PREMO section IV): the worker marks only when a reach starts.

Consumes per-frame hand points (the extreme point of the worker's points towards the shared
area), the frames' stamps, the start marks and the region volumes; produces a label per frame
and the reaches found. A reach marked at t_i to region l_i ends when the hand enters l_i and
stays inside it continuously for `s_timer_s`: the frames from t_i to that entry get l_i. A reach
whose hand never settles in its region before the next mark (or within `max_reach_s`) is
labelled -1, as is every frame outside a reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.predictor.recording import ReachMark, Recording, RegionVolumes

NO_REGION = -1
TOWARDS_SHARED_AREA = (-1.0, 0.0, 0.0)  # the worker at the station faces the robot, along -x


@dataclass(frozen=True)
class LabelConfig:
    s_timer_s: float = 0.2
    max_reach_s: float = 3.0
    towards_shared_area: tuple[float, float, float] = TOWARDS_SHARED_AREA


@dataclass(frozen=True)
class Reach:
    start_s: float
    mark_region: int  # what the worker marked
    region: int  # the label its frames got: mark_region, or -1 if the hand never settled
    end_s: float | None  # when the hand entered the region for good


def extreme_point(points: NDArray, direction: NDArray) -> NDArray[np.float64]:
    """The point furthest along `direction`, NaN for an empty frame."""
    if len(points) == 0:
        return np.full(3, np.nan)
    return np.asarray(points[int(np.argmax(points @ direction))], dtype=np.float64)


def hand_points(recording: Recording, config: LabelConfig) -> NDArray[np.float64]:
    direction = np.asarray(config.towards_shared_area, dtype=np.float64)
    return np.array(
        [extreme_point(recording.points_at(i), direction) for i in range(recording.n_frames)]
    ).reshape(-1, 3)


def _inside(points: NDArray, volume: tuple[NDArray, NDArray]) -> NDArray[np.bool_]:
    lower, upper = volume
    with np.errstate(invalid="ignore"):
        return np.all((points >= lower) & (points <= upper), axis=1)


def find_reach_end(
    stamps_s: NDArray, inside: NDArray[np.bool_], start: int, stop: int, s_timer_s: float
) -> int | None:
    """First frame in [start, stop) from which the hand stays inside for `s_timer_s`."""
    j = start
    while j < stop:
        if not inside[j]:
            j += 1
            continue
        k = j
        while k + 1 < len(inside) and inside[k + 1] and stamps_s[k + 1] - stamps_s[j] < s_timer_s:
            k += 1
        if k + 1 < len(inside) and inside[k + 1]:
            return j  # the run lasts at least s_timer_s
        j = k + 1
    return None


def label_frames(
    stamps_s: NDArray,
    hands: NDArray,
    marks: tuple[ReachMark, ...],
    regions: RegionVolumes,
    config: LabelConfig,
) -> tuple[NDArray[np.int64], list[Reach]]:
    labels = np.full(len(stamps_s), NO_REGION, dtype=np.int64)
    reaches = []
    starts = [m.start_s for m in marks]
    for i, mark in enumerate(marks):
        first = int(np.searchsorted(stamps_s, mark.start_s))
        limit = mark.start_s + config.max_reach_s
        if i + 1 < len(marks):
            limit = min(limit, starts[i + 1])
        stop = int(np.searchsorted(stamps_s, limit))
        end = None
        if mark.region in regions:
            inside = _inside(hands, regions[mark.region])
            end = find_reach_end(stamps_s, inside, first, stop, config.s_timer_s)
        if end is None:
            reaches.append(Reach(mark.start_s, mark.region, NO_REGION, None))
            continue
        labels[first : end + 1] = mark.region
        reaches.append(Reach(mark.start_s, mark.region, mark.region, float(stamps_s[end])))
    return labels, reaches
