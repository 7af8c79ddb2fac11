"""The predictor on an isolated in-process session: cluster messages in, region predictions out,
with a small model trained here on synthetic reaches; and without a usable model."""

from __future__ import annotations

import contextlib
import json
import threading
from pathlib import Path

import numpy as np
import pytest

from common import keys
from common.codec import encode
from common.messages import RegionPrediction
from common.runtime import ServiceRuntime
from services.predictor.dataset import frame_table
from services.predictor.evaluation import distance_ratio
from services.predictor.features import FeatureConfig, FeatureHistory
from services.predictor.labelling import LabelConfig
from services.predictor.model import RegionModel
from services.predictor.recording import default_regions
from services.predictor.service import Predictor
from services.predictor.settings import PredictorSettings
from services.predictor.training import TrainConfig, train_model
from tests.conftest import wait_for
from tests.reach_fixtures import clusters_message, synthetic_recording

CELL = "pred1"
SCRIPT = {"vary_body": False, "reach_probability": 0.95}


@pytest.fixture(scope="module")
def model_path(tmp_path_factory) -> Path:
    features, labelling = FeatureConfig(), LabelConfig()
    tables = [frame_table(synthetic_recording(s, 30.0, **SCRIPT), features, labelling)
              for s in range(8)]  # fmt: skip
    config = TrainConfig(trees=30, test_fraction=0.0, jobs=1)
    model, _ = train_model(tables, features, labelling, config, folds=[i % 3 for i in range(8)])
    return model.save(tmp_path_factory.mktemp("model") / "region_model.npz")


@contextlib.contextmanager
def predictor_node(session, model: Path):
    settings = PredictorSettings(cell=CELL, instance="p1", mode="peer", model=model)
    runtime = ServiceRuntime("predictor", settings, session=session)
    node = Predictor(runtime, settings)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    predictions: list[RegionPrediction] = []
    runtime.subscribe(keys.region_prediction(CELL), RegionPrediction, "probe", predictions.append)
    try:
        yield runtime, session.declare_publisher(keys.humans(CELL)), predictions
    finally:
        runtime.close()
        thread.join(5)


def complete_features(stamps_s) -> int:
    """How many frames of an unbroken stream have a complete F(t): one prediction each."""
    history = FeatureHistory(FeatureConfig())
    frame = np.zeros(FeatureConfig().n_voxels, np.int8)
    return sum(history.push(float(t), frame) is not None for t in stamps_s)


def handled(runtime: ServiceRuntime, predictions: list) -> int:
    return len(predictions) + runtime.counters.get("warming_up")


def publish_in_turn(runtime, publisher, predictions, messages) -> None:
    """Each message once the node has dealt with the one before: the node keeps only the
    newest, and a skipped frame would break its feature history."""
    for i, message in enumerate(messages):
        before = handled(runtime, predictions)
        publisher.put(encode(message))
        wait_for(lambda b=before: handled(runtime, predictions) > b, 10, f"message {i} handled")


def test_names_the_region_of_most_reaches_before_the_hand_arrives(isolated_session, model_path):
    recording = synthetic_recording(101, 30.0, **SCRIPT)
    messages = [clusters_message(CELL, i, float(recording.stamps_s[i]), recording.points_at(i))
                for i in range(recording.n_frames)]  # fmt: skip
    with predictor_node(isolated_session, model_path) as (runtime, publisher, predictions):
        publish_in_turn(runtime, publisher, predictions, messages)
    by_stamp = {p.source_stamp_ns: p for p in predictions}
    assert len(by_stamp) == complete_features(recording.stamps_s)
    right = []
    for mark in recording.marks:
        frames = np.flatnonzero((recording.stamps_s >= mark.start_s)
                                & (recording.stamps_s <= mark.end_s))  # fmt: skip
        ratio = distance_ratio(recording.truth_hand[frames])
        halfway = frames[np.flatnonzero(ratio >= 0.5)[0]]
        prediction = by_stamp[round(recording.stamps_s[halfway] * 1e9)]
        assert recording.stamps_s[halfway] < mark.end_s  # before the hand is in the box
        assert prediction.probabilities.sum() == pytest.approx(1.0)
        right.append(prediction.region == mark.region)
    assert len(right) >= 5 and np.mean(right) >= 0.6, right
    # The model learnt where its regions are from the recordings (the default cell's boxes);
    # each prediction carries the volume of its region nearest the robot.
    volumes = default_regions()
    model = RegionModel.load(model_path)
    assert set(model.regions) == set(model.labels) - {-1}
    for label, (lower, upper) in model.regions.items():
        np.testing.assert_allclose(np.vstack([lower, upper]), np.vstack(volumes[label]))
    for p in predictions:
        if p.region_closest_to_robot == -1:
            assert p.region_lower_m is None
        else:
            lower, upper = volumes[p.region_closest_to_robot]
            np.testing.assert_allclose(p.region_lower_m, lower)
            np.testing.assert_allclose(p.region_upper_m, upper)


def test_without_a_model_it_says_so_and_publishes_nothing(isolated_session, tmp_path):
    with predictor_node(isolated_session, tmp_path / "none.npz") as (
        runtime,
        publisher,
        predictions,
    ):
        for i in range(20):
            publisher.put(encode(clusters_message(CELL, i, i / 30, np.ones((5, 3)))))
        wait_for(lambda: runtime.counters.get("received.humans") == 20, 5, "messages received")
        assert "no model at" in runtime.status().notes[0]
        assert runtime.counters.get("published.region_prediction") == 0
    assert predictions == []


def test_empty_and_out_of_view_clusters_are_predicted_on_not_fatal(isolated_session, model_path):
    far = np.full((50, 3), 9.0)  # all outside the region of interest
    messages = [clusters_message(CELL, i, i / 30, far if i % 2 else np.zeros((0, 3)))
                for i in range(30)]  # fmt: skip
    with predictor_node(isolated_session, model_path) as (runtime, publisher, predictions):
        publish_in_turn(runtime, publisher, predictions, messages)
        assert runtime.counters.get("prediction_errors") == 0
    assert len(predictions) == complete_features(np.arange(30) / 30) > 0


def test_a_model_of_other_features_is_refused(isolated_session, model_path, tmp_path):
    from services.predictor.model import RegionModel

    model = RegionModel.load(model_path)
    other = RegionModel(model.forest, FeatureConfig(kappa0=4), model.labelling)
    path = other.save(tmp_path / "other.npz")
    with predictor_node(isolated_session, path) as (runtime, _, predictions):
        notes = runtime.status().notes
    assert "unusable model" in notes[0] and "kappa0: model 4 != running 6" in notes[0]
    assert predictions == []


def test_a_model_no_check_foresaw_is_unusable_not_fatal(isolated_session, model_path, tmp_path):
    """A header of the right version whose regions are a list: the service says so and runs."""
    with np.load(model_path) as stored:
        arrays = {name: stored[name] for name in stored.files}
    header = json.loads(str(arrays.pop("header")))
    path = tmp_path / "regions_as_list.npz"
    np.savez(path, header=np.array(json.dumps({**header, "regions": []})), **arrays)
    with predictor_node(isolated_session, path) as (runtime, _, predictions):
        notes = runtime.status().notes
    assert notes[0].startswith("unusable model: AttributeError"), notes
    assert predictions == []
