"""Scoring a model's predictions against the progress of each motion."""

from __future__ import annotations

import numpy as np

from services.predictor.evaluation import TrialResult, box_reaches_from_half_time

CLASSES = np.array([-1, 0, 1])


def _trial(truth: int, predicted: list[int | None], ratios: list[float]) -> TrialResult:
    """Frames 0.1 s apart from t = 1 s; None where there is no prediction yet."""
    probabilities = np.full((len(predicted), len(CLASSES)), np.nan)
    for i, label in enumerate(predicted):
        if label is not None:
            probabilities[i] = 0.1
            probabilities[i, list(CLASSES).index(label)] = 0.8
    stamps = 1.0 + 0.1 * np.arange(len(predicted))
    return TrialResult(0, 0, truth, np.array(ratios), probabilities, CLASSES, {}, stamps,
                       (1.0, float(stamps[-1])))  # fmt: skip


def test_half_way_by_time_is_not_half_way_by_distance():
    # The hand starts slowly: half the time (t = 1.2 s) is a quarter of the way.
    trial = _trial(1, [0, 0, 0, 1, 1], [0.0, 0.1, 0.25, 0.5, 1.0])
    assert trial.prediction_from_half_time() == 0
    assert trial.correct_at(0.5)


def test_the_first_frame_with_a_prediction_from_half_time_counts():
    trial = _trial(1, [None, None, None, 1, 0], [0.0, 0.1, 0.25, 0.5, 1.0])
    assert trial.correct_at(0.25) is False  # no prediction yet is wrong by distance
    assert trial.prediction_from_half_time() == 1


def test_only_reaches_into_a_box_with_a_prediction_are_scored():
    results = [
        _trial(1, [1, 1, 1], [0.0, 0.5, 1.0]),
        _trial(0, [1, 1, 1], [0.0, 0.5, 1.0]),
        _trial(-1, [-1, -1, -1], [0.0, 0.5, 1.0]),  # a motion to no region: not a reach
        _trial(0, [None, None, None], [0.0, 0.5, 1.0]),  # never predicted: not scored
    ]
    assert box_reaches_from_half_time(results) == {"reaches": 2, "right": 1, "accuracy": 0.5}
    assert box_reaches_from_half_time([]) == {"reaches": 0, "right": 0, "accuracy": None}
