"""The predictor node: the worker's clusters in, the reach-region prediction out.

Consumes `perception/humans` (queued, so that no frame the feature history needs is skipped;
the points of every cluster not ruled out as a person are the worker) and `robot/state`
(newest value, to rank the predicted regions by their distance to the robot); produces
`prediction/region` for every cluster message whose F(t) is complete, stamped with the
clusters' capture stamp. The prediction itself is `RegionPredictor` (pure). Without a usable
model the node says why in its status and logs and publishes nothing, so the safety FIS runs
without predictions.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from common import keys
from common.messages import HumanClusters, RegionPrediction, RobotState
from common.runtime import ServiceRuntime, ThrottledLog
from services.predictor.model import ModelError, RegionModel
from services.predictor.predictor import Prediction, RegionPredictor
from services.predictor.settings import PredictorSettings

log = logging.getLogger(__name__)
SERVICE = "predictor"
QUEUE_FRAMES = 15  # half a second of cluster messages; beyond that the oldest wait is lost


def worker_points(message: HumanClusters) -> np.ndarray:
    """Points of the clusters that may be a person (not the ones ruled out)."""
    keep = [i for i, label in enumerate(message.labels) if label != "not_person"]
    if not keep or message.points.shape[0] == 0:
        return np.zeros((0, 3), np.float32)
    return message.points[np.isin(message.point_cluster, keep)]


class Predictor:
    def __init__(self, runtime: ServiceRuntime, settings: PredictorSettings) -> None:
        self._runtime = runtime
        self._settings = settings
        self._throttled = ThrottledLog(log)
        self._model_problem = ""
        self._predictor = self._load(settings)
        self._humans = runtime.queue(
            keys.humans(settings.cell), HumanClusters, "humans", maxsize=QUEUE_FRAMES
        )
        self._robot = runtime.latest(keys.robot_state(settings.cell), RobotState, "robot_state")
        self._pub = runtime.publisher(keys.region_prediction(settings.cell), "region_prediction")
        self._last: Prediction | None = None
        runtime.add_status(self._status_details)
        runtime.set_notes(self._notes)

    def _load(self, settings: PredictorSettings) -> RegionPredictor | None:
        if not settings.model.is_file():
            self._model_problem = (
                f"no model at {settings.model} (python -m services.predictor default-model "
                "makes one): publishing no predictions"
            )
            log.error("%s", self._model_problem)
            return None
        try:
            model = RegionModel.load(settings.model, expected=settings.feature_config())
        except ModelError as error:
            self._model_problem = f"unusable model: {error}: publishing no predictions"
            log.error("%s", self._model_problem)
            return None
        except Exception as error:  # a file no check foresaw must not stop the service
            self._model_problem = (
                f"unusable model: {type(error).__name__}: {error}: publishing no predictions"
            )
            log.error("%s", self._model_problem, exc_info=True)
            return None
        log.info(
            "model %s: labels %s, %d trees", settings.model, model.labels, model.forest.n_trees
        )
        return RegionPredictor(model, set_threshold=settings.set_threshold)

    def run(self) -> None:
        stop = self._runtime.stop_event
        while not stop.is_set():
            message = self._humans.get(timeout=0.1)
            if message is None or self._predictor is None:
                continue
            try:
                with self._runtime.processing():
                    self.predict_and_publish(message)
            except Exception:
                self._runtime.counters.add("prediction_errors")
                self._throttled.warning("error", "prediction failed", exc_info=True)

    def predict_and_publish(self, message: HumanClusters) -> Prediction | None:
        points = worker_points(message)
        prediction = self._predictor.update(
            message.source_stamp_ns / 1e9, points, self._robot_spheres()
        )
        if prediction is None:
            self._runtime.counters.add("warming_up")
            return None
        self._pub.put(
            RegionPrediction(
                cell=self._settings.cell,
                seq=self._pub.next_seq(),
                stamp_ns=time.time_ns(),
                source_stamp_ns=message.source_stamp_ns,
                labels=prediction.labels,
                probabilities=prediction.probabilities,
                region=prediction.region,
                region_closest_to_robot=prediction.region_closest_to_robot,
                **_volume_fields(prediction.region_volume),
            )
        )
        self._runtime.counters.add(f"predicted.{prediction.region}")
        self._last = prediction
        return prediction

    def _robot_spheres(self) -> np.ndarray | None:
        state = self._robot.peek()
        if state is None or self._robot.age_s() > self._settings.robot_state_timeout_s:
            return None
        return np.asarray(state.link_spheres)

    def _status_details(self) -> dict[str, float | int | str | None]:
        last = self._last
        return {
            "model": str(self._settings.model),
            "model_loaded": self._predictor is not None,
            "region": None if last is None else last.region,
            "region_closest_to_robot": None if last is None else last.region_closest_to_robot,
            "history_gaps": None if self._predictor is None else self._predictor.history.gaps,
            "history_duplicates": (
                None if self._predictor is None else self._predictor.history.duplicates
            ),
            "forest_ms": None if last is None else last.stage_ms.get("forest"),
        }

    def _notes(self) -> tuple[str, ...]:
        return (self._model_problem,) if self._model_problem else ()


def _volume_fields(volume) -> dict:
    if volume is None:
        return {}
    lower, upper = volume
    return {"region_lower_m": tuple(map(float, lower)), "region_upper_m": tuple(map(float, upper))}
