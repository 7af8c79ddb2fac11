"""What the demo watches on the bus: rates, latencies, robot speed scaling, ground truth."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import zenoh

from common import keys
from common.codec import CodecError, decode
from common.messages import (
    ClosestPoints,
    DepthFrame,
    HumanClusters,
    RegionPrediction,
    RobotState,
    SimTruth,
    SpeedOverride,
    ThermalFrame,
)


@dataclass
class StreamStats:
    count: int = 0
    latencies_ms: list[float] = field(default_factory=list)
    first_s: float | None = None
    last_s: float | None = None
    decode_errors: int = 0

    def add(self, latency_ms: float) -> None:
        now = time.monotonic()
        self.count += 1
        self.first_s = now if self.first_s is None else self.first_s
        self.last_s = now
        self.latencies_ms.append(latency_ms)

    def rate_hz(self) -> float:
        if self.count < 2 or self.first_s is None or self.last_s is None:
            return 0.0
        return (self.count - 1) / max(self.last_s - self.first_s, 1e-9)

    def summary(self) -> dict[str, float | int]:
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        return {
            "received": self.count,
            "rate_hz": round(self.rate_hz(), 2),
            "latency_ms_p50": round(float(np.percentile(lat, 50)), 3),
            "latency_ms_p99": round(float(np.percentile(lat, 99)), 3),
            "decode_errors": self.decode_errors,
        }


@dataclass(frozen=True)
class PredictionHit:
    """A region prediction for a frame set captured during a true reach."""

    reach_start_ns: int | None
    progress: float | None  # through the reach by time, 0 at its start and 1 at its end
    right: bool


def reach_progress(stamp_ns: int, start_ns: int | None, end_ns: int | None) -> float | None:
    """How far through a reach (by time) a capture is; None when the reach's span is unknown."""
    if start_ns is None or end_ns is None or end_ns <= start_ns:
        return None
    return (stamp_ns - start_ns) / (end_ns - start_ns)


class CellObserver:
    """Subscribes to every stream of a cell and keeps what the demo summary needs."""

    def __init__(self, session: zenoh.Session, cell: str) -> None:
        self._lock = threading.Lock()
        self.streams: dict[str, StreamStats] = defaultdict(StreamStats)
        self.k_series: list[tuple[float, float, int, str]] = []  # (t, applied k, cycle, mode)
        self.truth_series: list[tuple[float, float | None, int]] = []
        # True distances while the robot moved (its newest state's applied k above 0).
        self.true_distances_moving_m: list[float] = []
        # (t, ms): capture to applied, per override made on a measurement.
        self.override_latency: list[tuple[float, float]] = []
        self.latest_depth: dict[str, DepthFrame] = {}
        self.latest_thermal: dict[str, ThermalFrame] = {}
        self._start = time.monotonic()
        self._last_override_source: int | None = None
        # Per capture stamp: the region reached into (-1: none), the reach's start and end.
        self._true_reach: dict[int, tuple[int, int | None, int | None]] = {}
        self.prediction_hits: list[PredictionHit] = []
        self._true_distance: dict[int, float] = {}
        self.distance_errors_m: list[float] = []
        # Last: a callback may run as soon as its subscriber is declared.
        self._subs = [
            session.declare_subscriber(keys.all_depth(cell), self._on_depth),
            session.declare_subscriber(keys.all_thermal(cell), self._on_thermal),
            session.declare_subscriber(keys.robot_state(cell), self._on_state),
            session.declare_subscriber(keys.truth(cell), self._on_truth),
            session.declare_subscriber(keys.override(cell), self._on_override),
            session.declare_subscriber(keys.closest(cell), self._on_closest),
            session.declare_subscriber(keys.humans(cell), self._on_humans),
            session.declare_subscriber(keys.region_prediction(cell), self._on_prediction),
        ]

    def _decode(self, model, sample, stream: str):
        try:
            return decode(model, sample.payload.to_bytes())
        except CodecError:
            with self._lock:
                self.streams[stream].decode_errors += 1
            return None

    def _record(self, stream: str, source_stamp_ns: int) -> None:
        with self._lock:
            self.streams[stream].add((time.time_ns() - source_stamp_ns) / 1e6)

    def _on_depth(self, sample: zenoh.Sample) -> None:
        stream = str(sample.key_expr)
        frame = self._decode(DepthFrame, sample, stream)
        if frame is not None:
            self._record(stream, frame.source_stamp_ns)
            self.latest_depth[frame.camera] = frame

    def _on_thermal(self, sample: zenoh.Sample) -> None:
        stream = str(sample.key_expr)
        frame = self._decode(ThermalFrame, sample, stream)
        if frame is not None:
            self._record(stream, frame.source_stamp_ns)
            self.latest_thermal[frame.camera] = frame

    def _on_state(self, sample: zenoh.Sample) -> None:
        state = self._decode(RobotState, sample, "robot/state")
        if state is None:
            return
        self._record("robot/state", state.source_stamp_ns)
        t = time.monotonic() - self._start
        with self._lock:
            self.k_series.append((t, state.applied_k, state.cycle, state.mode))
            # Counted once per override: at the first state that applies it.
            # Only an override made on a measurement (its source a capture stamp of the
            # frames): a fail-safe stop is stamped when it is made, its "latency" is none.
            source = state.override_source_stamp_ns
            if (source is not None and source != self._last_override_source
                    and source in self._true_reach):  # fmt: skip
                self.override_latency.append((t, (state.stamp_ns - source) / 1e6))
            self._last_override_source = source

    def _on_truth(self, sample: zenoh.Sample) -> None:
        truth = self._decode(SimTruth, sample, "sim/truth")
        if truth is None:
            return
        self._record("sim/truth", truth.source_stamp_ns)
        reach = (truth.reaching_region, truth.reach_start_ns, truth.reach_end_ns)
        self._true_reach[truth.stamp_ns] = reach
        if len(self._true_reach) > 600:
            self._true_reach.pop(next(iter(self._true_reach)))
        if truth.min_distance_m is not None:
            self._true_distance[truth.stamp_ns] = truth.min_distance_m
            if len(self._true_distance) > 600:  # keep the last 20 s
                self._true_distance.pop(next(iter(self._true_distance)))
        with self._lock:
            if truth.min_distance_m is not None and self.k_series and self.k_series[-1][1] > 0:
                self.true_distances_moving_m.append(truth.min_distance_m)
            self.truth_series.append(
                (time.monotonic() - self._start, truth.min_distance_m, truth.reaching_region)
            )

    def _on_closest(self, sample: zenoh.Sample) -> None:
        closest = self._decode(ClosestPoints, sample, "perception/closest")
        if closest is None:
            return
        self._record("perception/closest", closest.source_stamp_ns)
        truth = self._true_distance.get(closest.source_stamp_ns)
        if closest.present and truth is not None:
            with self._lock:
                self.distance_errors_m.append(closest.distance_m - truth)

    def _on_humans(self, sample: zenoh.Sample) -> None:
        humans = self._decode(HumanClusters, sample, "perception/humans")
        if humans is not None:
            self._record("perception/humans", humans.source_stamp_ns)

    def _on_prediction(self, sample: zenoh.Sample) -> None:
        prediction = self._decode(RegionPrediction, sample, "prediction/region")
        if prediction is None:
            return
        self._record("prediction/region", prediction.source_stamp_ns)
        stamp = prediction.source_stamp_ns
        region, start_ns, end_ns = self._true_reach.get(stamp, (-1, None, None))
        if region >= 0:
            hit = PredictionHit(start_ns, reach_progress(stamp, start_ns, end_ns),
                                prediction.region == region)  # fmt: skip
            with self._lock:
                self.prediction_hits.append(hit)

    def _on_override(self, sample: zenoh.Sample) -> None:
        override = self._decode(SpeedOverride, sample, "safety/override")
        if override is not None:
            self._record("safety/override", override.source_stamp_ns)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
