"""Online reach-region prediction: the worker's points in, per-region probabilities out.

Consumes, frame after frame, the capture stamp and the points of the worker (every cluster
not ruled out as a person) and, when known, the robot's link spheres; produces a `Prediction`:
the probability of every label of the model (-1 is "no region"), the most probable label,
and F-PREMO's eq. 2 choice: among the predicted set (the regions at least `set_threshold`
probable, and the most probable one), the region closest to the robot, measured to the
regions' volumes, and that volume (the model's, from the recordings it learnt from; for a
model without them, the default cell's boxes of common/regions.py). Pure: no bus, no clock;
the service wires it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from common.regions import box_to_spheres_distance
from services.predictor.features import FeatureHistory, occupancy
from services.predictor.labelling import NO_REGION
from services.predictor.model import RegionModel
from services.predictor.recording import RegionVolumes, default_regions


@dataclass(frozen=True)
class Prediction:
    stamp_s: float
    labels: tuple[int, ...]
    probabilities: NDArray[np.float64]
    region: int
    region_closest_to_robot: int
    stage_ms: dict[str, float] = field(default_factory=dict)
    # Lower and upper corners of region_closest_to_robot's volume; None for "no region".
    region_volume: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None


class RegionPredictor:
    def __init__(
        self,
        model: RegionModel,
        *,
        set_threshold: float = 0.3,
        regions: RegionVolumes | None = None,
    ) -> None:
        self.model = model
        self.set_threshold = set_threshold
        if regions is None:
            regions = model.regions or default_regions()
        self.regions = regions
        self.history = FeatureHistory(model.features)
        self._labels = np.asarray(model.labels)
        self.model.forest.warm_up()

    def update(
        self, stamp_s: float, points: NDArray, robot_spheres: NDArray | None = None
    ) -> Prediction | None:
        """The prediction at this frame; None while F(t) lacks a frame it needs."""
        start = time.perf_counter()
        frame = occupancy(points, self.model.features)
        voxelised = time.perf_counter()
        vector = self.history.push(stamp_s, frame)
        featured = time.perf_counter()
        if vector is None:
            return None
        probabilities = self.model.probabilities(vector)
        done = time.perf_counter()
        region = int(self._labels[int(np.argmax(probabilities))])
        stage_ms = {
            "voxelise": (voxelised - start) * 1e3,
            "features": (featured - voxelised) * 1e3,
            "forest": (done - featured) * 1e3,
        }
        closest = self.closest_to_robot(probabilities, region, robot_spheres)
        return Prediction(
            stamp_s, tuple(int(v) for v in self._labels), probabilities, region, closest, stage_ms,
            self.regions.get(closest),
        )  # fmt: skip

    def predicted_set(self, probabilities: NDArray, region: int) -> list[int]:
        chosen = {
            int(c)
            for c, p in zip(self._labels, probabilities, strict=True)
            if p >= self.set_threshold and c != NO_REGION
        }
        if region != NO_REGION:
            chosen.add(region)
        return sorted(chosen)

    def closest_to_robot(
        self, probabilities: NDArray, region: int, robot_spheres: NDArray | None
    ) -> int:
        """F-PREMO eq. 2: of the predicted set, the region nearest the robot's spheres (the
        most probable one when the robot is not known); -1 for an empty set."""
        candidates = [r for r in self.predicted_set(probabilities, region) if r in self.regions]
        if not candidates:
            return NO_REGION
        if robot_spheres is None or len(robot_spheres) == 0:
            probability = dict(zip(self._labels.tolist(), probabilities, strict=True))
            return max(candidates, key=probability.__getitem__)
        gaps = [box_to_spheres_distance(*self.regions[r], robot_spheres) for r in candidates]
        return candidates[int(np.argmin(gaps))]
