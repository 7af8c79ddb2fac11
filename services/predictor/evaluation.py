"""Evaluation: how early the model names the right region (F-PREMO fig. 10).

Consumes a model and frame tables it has not been trained on; produces, per trial (every
start mark), the prediction at every frame of the motion and the motion's progress, the
normalised distance ratio: 0 at the start, 1 with the hand where the motion ends
(1 - |h(t) - h_end| / |h_start - h_end|, kept non-decreasing). "Accuracy at r" is the fraction
of trials whose prediction is right at the first frame the ratio reaches r, i.e. from the
first r of the motion. A trial's truth is the region the worker marked (-1 for a motion to no
region); where nobody knows a motion's end (a recording from the bus), it lasts until the
labels end it, else `max_reach_s` or the next mark. The hand is the simulator's hand keypoint
where the table has it, else the perceived hand point. `box_reaches_from_half_time` scores
as the demo's summary scores the live predictions, by time rather than distance.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from services.predictor.dataset import FrameTable, table_features
from services.predictor.labelling import NO_REGION
from services.predictor.model import RegionModel, weigh_no_region

RATIOS = tuple(round(0.1 * i, 1) for i in range(11))


@dataclass(frozen=True)
class TrialResult:
    table: int
    mark: int
    truth: int
    ratios: NDArray[np.float64]  # per frame of the motion, non-decreasing
    probabilities: NDArray[np.float64]  # (frames, classes) the model's; NaN before F(t) exists
    classes: NDArray[np.int64]
    meta: dict
    stamps_s: NDArray[np.float64] | None = None  # per frame of the motion
    span_s: tuple[float, float] | None = None  # the motion's start and end

    @property
    def predicted(self) -> NDArray[np.int64]:
        """The most probable label per frame, -2 where there is no prediction yet."""
        known = np.isfinite(self.probabilities).all(axis=1)
        best = np.argmax(np.nan_to_num(self.probabilities, nan=-1.0), axis=1)
        return np.where(known, self.classes[best], -2)

    def frame_at(self, ratio: float) -> int:
        reached = np.flatnonzero(self.ratios >= ratio - 1e-9)
        return int(reached[0]) if len(reached) else len(self.ratios) - 1

    def prediction_at(self, ratio: float) -> int:
        return int(self.predicted[self.frame_at(ratio)])

    def correct_at(self, ratio: float) -> bool:
        return self.prediction_at(ratio) == self.truth

    def prediction_from_half_time(self) -> int | None:
        """The prediction of the first frame that has one, half-way through the motion's time
        or later, as the demo's summary scores it; None without one."""
        if self.stamps_s is None or self.span_s is None:
            return None
        start, end = self.span_s
        known = self.predicted != -2
        later = np.flatnonzero(known & (self.stamps_s >= start + 0.5 * (end - start) - 1e-9))
        return int(self.predicted[later[0]]) if len(later) else None

    def reweighted(self, no_region_weight: float) -> TrialResult:
        weighted = weigh_no_region(self.probabilities, self.classes, no_region_weight)
        return replace(self, probabilities=weighted)


def frame_probabilities(model: RegionModel, table: FrameTable) -> NDArray[np.float64]:
    """The model's probabilities at every frame (NaN before the history is full)."""
    features, index = table_features(table, model.features)
    probabilities = np.full((table.n_frames, len(model.labels)), np.nan)
    if len(index):
        probabilities[index] = model.probabilities_batch(features)
    return probabilities


def distance_ratio(hands: NDArray[np.float64]) -> NDArray[np.float64]:
    """Progress of a hand path (T, 3) towards its last point, in [0, 1], non-decreasing."""
    filled = hands.copy()
    for axis in range(3):
        seen = np.isfinite(filled[:, axis])
        if seen.any() and not seen.all():
            filled[:, axis] = np.interp(
                np.arange(len(filled)), np.flatnonzero(seen), filled[seen, axis]
            )
    if not np.isfinite(filled).all():
        return np.linspace(0.0, 1.0, len(hands))
    span = float(np.linalg.norm(filled[0] - filled[-1]))
    if span < 1e-6:
        return np.linspace(0.0, 1.0, len(hands))
    progress = 1.0 - np.linalg.norm(filled - filled[-1], axis=1) / span
    return np.maximum.accumulate(np.clip(progress, 0.0, 1.0))


def trial_results(model: RegionModel, tables: list[FrameTable]) -> list[TrialResult]:
    results = []
    for t, table in enumerate(tables):
        probabilities = frame_probabilities(model, table)
        hands = table.truth_hand if table.truth_hand is not None else table.hands
        for m, mark in enumerate(table.marks):
            end_s = motion_end_s(table, m, model.labelling.max_reach_s)
            frames = np.flatnonzero((table.stamps_s >= mark.start_s) & (table.stamps_s <= end_s))
            if len(frames) < 2:
                continue
            ratios = distance_ratio(hands[frames])
            results.append(
                TrialResult(
                    t,
                    m,
                    mark.region,
                    ratios,
                    probabilities[frames],
                    model.forest.classes,
                    table.meta,
                    table.stamps_s[frames],
                    (mark.start_s, end_s),
                )
            )
    return results


def motion_end_s(table: FrameTable, m: int, max_reach_s: float) -> float:
    """The end of mark m's motion: the simulator's, else where the labels end the reach, else
    the longest reach (or the next mark, if sooner)."""
    mark, reach = table.marks[m], table.reaches[m]
    if mark.end_s is not None:
        return mark.end_s
    if reach.end_s is not None:
        return reach.end_s
    later = [k.start_s for k in table.marks[m + 1 :]]
    return min([mark.start_s + max_reach_s, *later])


def accuracy_by_ratio(results: list[TrialResult], ratios=RATIOS) -> dict[str, float]:
    if not results:
        return {}
    return {f"{r:.1f}": float(np.mean([x.correct_at(r) for x in results])) for r in ratios}


def box_reaches_from_half_time(results: list[TrialResult]) -> dict[str, float | int | None]:
    """Reaches into a box scored at their first prediction half-way through by time or later,
    as the demo's summary scores the live predictions. Half-way by time is earlier in the
    motion than half-way by distance (the hand starts slowly), and the motions to no region,
    which the distance ratios score too, are the easier ones, so this reads lower."""
    scored = [(r.truth, r.prediction_from_half_time()) for r in results if r.truth != NO_REGION]
    scored = [(truth, label) for truth, label in scored if label is not None]
    right = sum(truth == label for truth, label in scored)
    return {"reaches": len(scored), "right": right,
            "accuracy": right / len(scored) if scored else None}  # fmt: skip


def accuracy_by_label(results: list[TrialResult], ratio: float) -> dict[str, float]:
    labels = sorted({r.truth for r in results})
    return {
        str(v): float(np.mean([r.correct_at(ratio) for r in results if r.truth == v]))
        for v in labels
    }
