"""The detector's side of human validation, off the safety path.

Consumes a thermal frame, the depth frame of the camera it is mounted with, and the clusters
of the same frame set (id -> points); runs the person detector on the fused RGB-MA image and
records, per cluster, the share of its points inside the boxes it is confident of and inside
any box it drew however doubtful (a doubted box keeps a cluster from being turned down) in
the `VerdictBook`.
`PersonCheckWorker` does this in its own thread on the newest job only, at whatever rate the
detector sustains, so the frame loop never waits for it.
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from services.sensor_fusion.detector import decode, person_detector
from services.sensor_fusion.fusion import Pinhole, register_depth_to_thermal, rgb_ma
from services.sensor_fusion.validation import (
    PersonBox,
    VerdictBook,
    shares_in_person_boxes,
    with_depth_extent,
)

log = logging.getLogger(__name__)
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "dt_cnn.pt"


@dataclass(frozen=True)
class CheckJob:
    time_s: float
    temperature_c: NDArray[np.float32]
    depth_mm: NDArray[np.uint16]
    clusters: dict[int, NDArray[np.float32]]


class PersonCheck:
    """The fused image, the detector and the per-cluster shares; pure apart from torch."""

    def __init__(
        self,
        weights: Path,
        depth_camera: Pinhole,
        thermal_camera: Pinhole,
        verdicts: VerdictBook,
        score_threshold: float = 0.5,
        doubt_threshold: float = 0.1,
    ) -> None:
        if not 0.0 < doubt_threshold <= score_threshold:
            # A doubt threshold above the confidence would drop the boxes between them.
            raise ValueError(
                f"doubt_threshold must lie in (0, score_threshold = {score_threshold}], "
                f"got {doubt_threshold}"
            )
        torch.set_num_threads(1)
        self._model = person_detector(in_channels=2, weights=weights)
        self._depth_camera = depth_camera
        self._thermal_camera = thermal_camera
        self._verdicts = verdicts
        self._score_threshold = score_threshold
        self._doubt_threshold = doubt_threshold

    def boxes(self, temperature_c: NDArray, depth_mm: NDArray) -> list[PersonBox]:
        """Every box scoring at least the doubt threshold, bounded in depth."""
        depth_m = register_depth_to_thermal(depth_mm, self._depth_camera, self._thermal_camera)
        fused = rgb_ma(temperature_c, depth_m)
        channels = np.stack([fused[..., 0], fused[..., 1]]).astype(np.float32) / 255.0
        with torch.no_grad():
            outputs = self._model(torch.from_numpy(channels)[None])
        return with_depth_extent(decode(outputs, self._doubt_threshold)[0], depth_m)

    def run(self, job: CheckJob) -> list[PersonBox]:
        """Records each cluster's shares in the verdict book; returns every box drawn."""
        boxes = self.boxes(job.temperature_c, job.depth_mm)
        for cluster_id, points in job.clusters.items():
            shares = shares_in_person_boxes(points, boxes, self._thermal_camera,
                                            self._score_threshold)  # fmt: skip
            if shares is not None:
                self._verdicts.record(cluster_id, shares[0], job.time_s, points, shares[1])
        return boxes


class PersonCheckWorker:
    """Runs `PersonCheck` in a thread on the newest submitted job."""

    def __init__(self, check: PersonCheck) -> None:
        self._check = check
        self._job: CheckJob | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.checked = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._loop, name="person-check", daemon=True)
        self._thread.start()

    def submit(self, job: CheckJob) -> None:
        with self._lock:
            self._job = job  # an unchecked older job is simply replaced
        self._wake.set()

    def _loop(self) -> None:
        _lower_thread_priority()
        while not self._stop.is_set():
            if not self._wake.wait(0.1):
                continue
            self._wake.clear()
            with self._lock:
                job, self._job = self._job, None
            if job is None:
                continue
            try:
                self._check.run(job)
                self.checked += 1
            except Exception:
                self.errors += 1
                log.exception("the person check failed; clusters stay unverified (persons)")

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(5)


def _lower_thread_priority(niceness: int = 10) -> None:
    """On Linux a thread has its own nice value: the scheduler then gives the frame loop the
    core first whenever both are ready, so the detector takes only the spare time."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), niceness)
    except (AttributeError, OSError) as error:
        log.info("the person check runs at normal priority (%s)", error)
