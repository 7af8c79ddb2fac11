"""Training: a dataset of F(t) and semi-automatic labels to a compiled region model.

Consumes frame tables (services.predictor.dataset); produces a `RegionModel` (scikit-learn's
random forest, compiled) and a summary: frames and trials per label, the held-out split (by
trial, so no reach is in both halves), held-out frame accuracy per label.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from sklearn.ensemble import RandomForestClassifier
from sklearn.model_selection import GroupShuffleSplit

from services.predictor.dataset import Dataset, FrameTable, build_dataset, is_augmented
from services.predictor.features import FeatureConfig
from services.predictor.forest import CompiledForest
from services.predictor.labelling import LabelConfig
from services.predictor.model import RegionModel
from services.predictor.recording import enclosing_regions


@dataclass(frozen=True)
class TrainConfig:
    trees: int = 100
    max_depth: int | None = None
    # Frames a leaf holds at least. 5 rather than pure leaves by the held-out training
    # participants' score (UE ADL, forest seeds 0 and 1: 0.942 and 0.941 against 0.924 and
    # 0.909); the forest is also a third the size.
    min_samples_leaf: int = 5
    # Features tried at each split: scikit-learn's "sqrt" (63 of 4000), or a count.
    max_features: str | int = "sqrt"
    test_fraction: float = 0.2
    seed: int = 0
    jobs: int = -1


def forest_classifier(config: TrainConfig) -> RandomForestClassifier:
    """scikit-learn's forest as the predictor trains it, before fitting and compiling."""
    return RandomForestClassifier(
        n_estimators=config.trees,
        max_depth=config.max_depth,
        min_samples_leaf=config.min_samples_leaf,
        max_features=config.max_features,
        random_state=config.seed,
        n_jobs=config.jobs,
        class_weight="balanced_subsample",
    )


def fit_forest(dataset: Dataset, rows: np.ndarray, config: TrainConfig) -> CompiledForest:
    forest = forest_classifier(config)
    forest.fit(dataset.features[rows], dataset.labels[rows])
    return CompiledForest.from_sklearn(forest)


def split_by_trial(dataset: Dataset, config: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """Train and held-out rows; every trial wholly on one side."""
    everything = np.arange(len(dataset.labels))
    if config.test_fraction <= 0 or len(np.unique(dataset.groups)) < 2:
        return everything, everything[:0]
    splitter = GroupShuffleSplit(1, test_size=config.test_fraction, random_state=config.seed)
    train, test = next(splitter.split(dataset.features, dataset.labels, dataset.groups))
    return train, test


def summary(dataset: Dataset, train: np.ndarray, test: np.ndarray, model: RegionModel) -> dict:
    """Counts, and the held-out frames' accuracy with the model's weight on "no region" (the
    weight itself is chosen on folds of all the recordings, held-out trials included)."""
    labels = [int(v) for v in np.unique(dataset.labels)]
    result = {
        "frames": len(dataset.labels),
        "trials": len(np.unique(dataset.groups)),
        "train_frames": len(train),
        "test_frames": len(test),
        "frames_per_label": {str(v): int((dataset.labels == v).sum()) for v in labels},
        "train_trials": len(np.unique(dataset.groups[train])),
        "test_trials": len(np.unique(dataset.groups[test])),
    }
    if len(test):
        probabilities = model.probabilities_batch(dataset.features[test])
        predicted = model.forest.classes[np.argmax(probabilities, axis=1)]
        truth = dataset.labels[test]
        result["test_frame_accuracy"] = float(np.mean(predicted == truth))
        result["test_accuracy_per_label"] = {
            str(v): float(np.mean(predicted[truth == v] == v)) for v in labels if (truth == v).any()
        }
    return result


def train_model(
    tables: list[FrameTable],
    features: FeatureConfig,
    labelling: LabelConfig,
    config: TrainConfig,
    info: dict | None = None,
    folds: list[int] | None = None,
) -> tuple[RegionModel, dict]:
    """A model trained on the training split, and the summary with its held-out scores.

    With `folds` (one per table: a participant, or a group of episodes), the weight on
    "no region" is chosen by holding each fold out in turn; without, it stays 1."""
    dataset = build_dataset(tables, features)
    if len(np.unique(dataset.labels)) < 2:
        raise ValueError("the recordings hold only one label: nothing to tell apart")
    train, test = split_by_trial(dataset, config)
    report: dict = {}
    weight = 1.0
    if folds is not None:
        # A setting of the model like the trees: chosen on the training tables' folds.
        weight, report["no_region_weight_scores"] = choose_no_region_weight(
            tables, folds, features, labelling, config
        )
    forest = fit_forest(dataset, train, config)
    regions = enclosing_regions([t.regions for t in tables if t.regions is not None])
    labels = set(forest.classes.tolist())
    known = {k: v for k, v in regions.items() if k in labels}
    model = RegionModel(forest, features, labelling, weight, regions=known)
    report = {**summary(dataset, train, test, model), **report, "trees": config.trees,
              "max_features": config.max_features, "min_samples_leaf": config.min_samples_leaf,
              "no_region_weight": weight}  # fmt: skip
    return replace(model, info={**(info or {}), "training": report}), report


def calibration_folds(tables: list[FrameTable], episode_folds: int = 3) -> list[int]:
    """Held-out groups for the "no region" weight: one per participant of motion capture,
    else the recordings dealt into a few folds."""
    participants = sorted({t.meta.get("participant", "") for t in tables})
    if len(participants) > 1:
        return [participants.index(t.meta.get("participant", "")) for t in tables]
    return [i % episode_folds for i in range(len(tables))]


NO_REGION_WEIGHTS = (0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0)
CALIBRATION_RATIOS = (0.4, 0.5)


def choose_no_region_weight(
    tables: list[FrameTable],
    folds: list[int],
    features: FeatureConfig,
    labelling: LabelConfig,
    config: TrainConfig,
    candidates: tuple[float, ...] = NO_REGION_WEIGHTS,
) -> tuple[float, dict[str, float]]:
    """The weight on P(-1) that names the most held-out trials right from the first 40 and
    50 % of their motion, over folds of the training tables (each fold held out once; its
    training copies out of the training, and not scored).
    Ties go to the larger weight, the one nearer the forest's own."""
    from services.predictor.evaluation import trial_results

    held_out = []
    for fold in sorted(set(folds)):
        inside = [t for t, f in zip(tables, folds, strict=True) if f != fold]
        outside = [
            t for t, f in zip(tables, folds, strict=True) if f == fold and not is_augmented(t)
        ]
        if not inside or not outside:
            continue
        dataset = build_dataset(inside, features)
        forest = fit_forest(dataset, np.arange(len(dataset.labels)), config)
        held_out += trial_results(RegionModel(forest, features, labelling), outside)
    if not held_out:
        return 1.0, {}
    scores = {}
    for weight in candidates:
        reweighted = [r.reweighted(weight) for r in held_out]
        scores[str(weight)] = float(
            np.mean([r.correct_at(q) for r in reweighted for q in CALIBRATION_RATIOS])
        )
    best = max(candidates, key=lambda w: (scores[str(w)], w))
    return best, scores
