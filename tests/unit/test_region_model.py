"""The region model file, the online predictor and its bad inputs, F-PREMO eq. 2."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from sklearn.ensemble import RandomForestClassifier

from services.predictor.features import FeatureConfig, occupancy
from services.predictor.forest import CompiledForest
from services.predictor.model import ModelError, ModelMismatchError, RegionModel, weigh_no_region
from services.predictor.predictor import RegionPredictor
from services.predictor.recording import default_regions

SMALL = FeatureConfig(roi_min_m=(0.3, -0.5, -0.05), roi_size_m=1.0, voxel_m=0.25, k0=1,
                      kappa0=2, kappa1=1)  # fmt: skip


def toy_model(config: FeatureConfig = SMALL, weight: float = 1.0) -> RegionModel:
    rng = np.random.default_rng(0)
    x = rng.integers(-1, 2, (300, config.n_features)).astype(np.int8)
    y = np.where(x[:, 0] > 0, 2, np.where(x[:, 1] > 0, 5, -1))
    forest = RandomForestClassifier(10, random_state=0).fit(x, y)
    return RegionModel(CompiledForest.from_sklearn(forest), config, no_region_weight=weight)


def test_model_round_trip_keeps_probabilities_and_settings(tmp_path):
    model = toy_model(weight=0.2)
    path = model.save(tmp_path / "m.npz")
    loaded = RegionModel.load(path, expected=SMALL)
    x = np.random.default_rng(1).integers(-1, 2, SMALL.n_features).astype(np.int8)
    np.testing.assert_array_equal(loaded.probabilities(x), model.probabilities(x))
    assert loaded.labels == (-1, 2, 5) and loaded.no_region_weight == 0.2


def test_a_model_keeps_its_regions_and_the_predictor_ranks_with_them(tmp_path):
    away = {2: (np.array([0.0, 1.0, 0.0]), np.array([0.1, 1.1, 0.2])),
            5: (np.array([0.4, -0.1, 0.0]), np.array([0.5, 0.1, 0.3]))}  # fmt: skip
    model = replace(toy_model(), regions=away)
    loaded = RegionModel.load(model.save(tmp_path / "m.npz"))
    assert loaded.regions.keys() == away.keys()
    np.testing.assert_array_equal(loaded.regions[2][1], away[2][1])
    predictor = RegionPredictor(loaded)
    probabilities = np.array([0.2, 0.35, 0.45])
    robot_over_5 = np.array([[0.45, 0.0, 0.5, 0.05]])
    assert predictor.closest_to_robot(probabilities, 2, robot_over_5) == 5
    # A model made before models kept their regions: the default cell's boxes.
    assert RegionPredictor(toy_model()).regions.keys() == default_regions().keys()


def test_a_prediction_carries_the_volume_of_its_region_closest_to_the_robot():
    volumes = {2: (np.zeros(3), np.full(3, 0.1)), 5: (np.ones(3), np.full(3, 1.2))}
    predictor = RegionPredictor(replace(toy_model(), regions=volumes), set_threshold=0.0)
    rng = np.random.default_rng(4)
    predictions = [predictor.update(i / 30, rng.uniform(0.3, 1.3, (50, 3))) for i in range(40)]
    made = [p for p in predictions if p is not None]
    assert made and all(
        (p.region_volume is None) == (p.region_closest_to_robot == -1) for p in made
    )
    for p in made:
        if p.region_volume is not None:
            assert p.region_volume is volumes[p.region_closest_to_robot]


def test_a_model_of_other_features_is_refused_with_the_difference(tmp_path):
    path = toy_model().save(tmp_path / "m.npz")
    with pytest.raises(ModelMismatchError, match=r"voxel_m: model 0.25 != running 0.1"):
        RegionModel.load(path, expected=FeatureConfig())


def test_files_that_are_not_models_are_refused(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(ModelError):
        RegionModel.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", header=np.array(json.dumps({"format": "x", "version": 1})))
    with pytest.raises(ModelError, match="not a version 1 region model"):
        RegionModel.load(tmp_path / "other.npz")
    with pytest.raises(ModelError):
        RegionModel.load(tmp_path / "missing.npz")


def test_no_region_weight_moves_only_the_no_region_share():
    p = np.array([0.8, 0.15, 0.05])
    weighted = weigh_no_region(p, np.array([-1, 2, 5]), 0.1)
    np.testing.assert_allclose(weighted.sum(), 1.0)
    np.testing.assert_allclose(weighted[1] / weighted[2], 3.0)
    assert weighted[0] < weighted[1]
    np.testing.assert_array_equal(weigh_no_region(p, np.array([0, 2, 5]), 0.1), p)


def test_one_frame_is_weighted_exactly_as_a_batch():
    model = toy_model(weight=0.15)
    x = np.random.default_rng(2).integers(-1, 2, (50, SMALL.n_features)).astype(np.int8)
    batch = model.probabilities_batch(x)
    for row, expected in zip(x, batch, strict=True):
        np.testing.assert_array_equal(model.probabilities(row), expected)
    assert not np.array_equal(batch, toy_model().probabilities_batch(x))


def test_predictor_survives_bad_input_and_waits_for_history():
    predictor = RegionPredictor(toy_model())
    n = SMALL.history_frames
    assert all(predictor.update(i / 30, np.zeros((0, 3))) is None for i in range(n - 1))
    empty = predictor.update((n - 1) / 30, np.zeros((0, 3)))
    assert empty is not None and empty.probabilities.sum() == pytest.approx(1.0)
    far = np.array([[10.0, 10.0, 10.0], [-5.0, 0.0, np.nan]])
    assert occupancy(far, SMALL).sum() == 0
    assert predictor.update(n / 30, far) is not None  # outside the ROI: an empty frame
    # A gap of a second: no feature mixes the frames before and after it.
    assert predictor.update(n / 30 + 1.0, far) is None
    assert predictor.history.gaps == 1


def test_eq2_picks_the_predicted_region_nearest_the_robot():
    predictor = RegionPredictor(toy_model(), set_threshold=0.3)
    labels = (-1, 2, 5)
    probabilities = np.array([0.2, 0.35, 0.45])  # both regions in the set
    lower, upper = default_regions()[2]
    near_box_2 = np.array([[*(0.5 * (lower + upper))[:2], 0.6, 0.05]])
    assert predictor.closest_to_robot(probabilities, 5, near_box_2) == 2
    assert predictor.closest_to_robot(probabilities, 5, None) == 5  # unknown robot: most probable
    assert predictor.closest_to_robot(np.array([0.8, 0.1, 0.1]), -1, near_box_2) == -1
    assert labels == predictor.model.labels
