"""The per-frame-set work of sensor fusion, pure: frames and robot spheres in, people out.

Consumes one depth frame per depth camera (uint16 mm), optionally a thermal frame (deg C),
the robot's link spheres of the instant closest to the frames, and the detector's verdicts
so far; produces the human clusters (points, temperatures, stable ids, labels) and the
closest human-robot pair with its Kalman-tracked point. Stages, timed one by one (the
paper's fig. 11 breakdown): foreground (eq. 11) and back-projection per camera, merge and
voxel downsampling, robot self-filter, connected-voxel clustering with stable ids,
temperatures from the thermal camera, closest pair (eq. 8), Kalman filter. The closest pair
is sought over the people (every cluster not shown otherwise) and, within the decoy guard,
over every cluster, however small: a hand seen on its own, its arm hidden, is too small to
be a person candidate anywhere else.

The detector is not a stage: it runs elsewhere at its own rate and only leaves verdicts in
the `VerdictBook`; a cluster without a recent verdict counts as a person.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from common.camera import CameraIntrinsics
from services.sensor_fusion.closest import ClosestPair, closest_pair, robot_gaps
from services.sensor_fusion.clustering import NOISE, ClusterTracker, euclidean_clusters
from services.sensor_fusion.fusion import Pinhole, sees_point, temperatures_at
from services.sensor_fusion.segmentation import (
    BackgroundModel,
    foreground_mask,
    in_voxels_of,
    pixels_to_cell_points,
    points_of_pixels,
    voxel_downsample,
    voxel_keys,
)
from services.sensor_fusion.self_filter import remove_robot_points
from services.sensor_fusion.tracking import ClosestPointTracker, MotionModel, TrackedPoint
from services.sensor_fusion.validation import Label, VerdictBook


def thin_points(points: NDArray, voxel_m: float) -> NDArray[np.intp]:
    """Indices of one point per voxel (the first), for a lighter cluster message."""
    if len(points) == 0:
        return np.zeros(0, np.intp)
    cells = np.floor(points / voxel_m).astype(np.int64)
    # A sort of one key per point: several times faster than unique rows (axis=0).
    _, first = np.unique(voxel_keys(np.ascontiguousarray(cells.T)), return_index=True)
    return np.sort(first)


MESSAGE_VOXEL_M = 0.04  # the default voxel of the cluster points sensor fusion publishes
_MEMORY_CELL_M = 0.5  # the boxes of what was seen are merged by cells this wide


def robot_pixels(
    depth_mm: NDArray[np.uint16],
    intrinsics: CameraIntrinsics,
    pose_cell_from_camera: NDArray[np.float64],
    spheres: NDArray[np.float64],
    padding_m: float,
) -> NDArray[np.bool_]:
    """The pixels (H, W) whose reading lies on the robot: within its padded link spheres.
    Only the pixels within the image rectangles the padded spheres can project into are
    tested (a tenth of the frame, or so)."""
    shown = (depth_mm != 0) & _sphere_rectangles(intrinsics, pose_cell_from_camera, spheres,
                                                 padding_m)  # fmt: skip
    points = pixels_to_cell_points(depth_mm, shown, intrinsics, pose_cell_from_camera)
    on_robot = np.zeros(depth_mm.shape, bool)
    on_robot.reshape(-1)[np.flatnonzero(shown)] = ~remove_robot_points(points, spheres,
                                                                       padding_m)  # fmt: skip
    return on_robot


def _sphere_rectangles(intrinsics, pose_cell_from_camera, spheres, padding_m) -> NDArray:
    """The pixels (H, W) within the bounds of each padded sphere's projection: any point in
    the ball has x and z within its box, so its pixel lies between the box's extremes."""
    height, width = intrinsics.height, intrinsics.width
    inside = np.zeros((height, width), bool)
    pose = np.asarray(pose_cell_from_camera, dtype=np.float64)
    balls = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    centres = (balls[:, :3] - pose[:3, 3]) @ pose[:3, :3]  # in the camera frame
    for (x, y, z), radius in zip(centres, balls[:, 3] + padding_m, strict=True):
        near, far = z - radius, z + radius
        if far <= 0.0:
            continue  # behind the camera
        if near <= 1e-3:
            inside[:] = True  # around the camera: anywhere
            return inside
        us = [intrinsics.cx + intrinsics.fx * a / b for a in (x - radius, x + radius)
              for b in (near, far)]  # fmt: skip
        vs = [intrinsics.cy + intrinsics.fy * a / b for a in (y - radius, y + radius)
              for b in (near, far)]  # fmt: skip
        left, right = max(int(np.floor(min(us))), 0), min(int(np.ceil(max(us))) + 1, width)
        top, bottom = max(int(np.floor(min(vs))), 0), min(int(np.ceil(max(vs))) + 1, height)
        if left < right and top < bottom:
            inside[top:bottom, left:right] = True
    return inside


def person_points(clusters, voxel_m: float = MESSAGE_VOXEL_M) -> NDArray:
    """The points of every cluster not ruled out as a person, thinned to one per voxel as
    sensor fusion publishes them: what the reach predictor takes as the worker."""
    kept = [c.points[thin_points(c.points, voxel_m)] for c in clusters if c.label != "not_person"]
    return np.vstack(kept) if kept else np.zeros((0, 3), np.float32)


@dataclass(frozen=True)
class PerceptionConfig:
    eps_bs_m: float = 0.03  # F-PREMO eq. 11
    noise_k: float = 4.0
    voxel_m: float = 0.02
    cluster_tolerance_m: float = 0.06
    eps_worker: int = 40  # clusters with more points are person candidates
    # Clusters smaller than eps_worker, of at least this many points, are fragments: they
    # count only within the decoy guard of the robot. A hand seen on its own is about 36
    # voxels of 2 cm; what the self-filter leaves of the robot is 1 or 2.
    eps_fragment: int = 8
    robot_padding_m: float = 0.04
    # Within this distance of the robot every cluster counts for the closest pair, even one
    # the detector showed not a person: at least the S of someone standing still beside the
    # robot at its full speed (B + C + Z_S + Z_R + v_R T_R: 0.40 + 1.0 x 0.15 m), since a
    # worker holding still can be missed by the detector check after check, and an arm
    # merged into a decoy's cluster must not be ignored.
    decoy_guard_m: float = 0.6
    # The background the robot hid at the fit is learned only this far from anyone seen: a
    # hand behind where it stood is within an arm's reach of the rest of the person.
    learn_clearance_m: float = 1.0
    # ... nor where anyone was seen this long before: someone who stepped behind where the
    # robot stood, out of every camera's view, before it moved off.
    learn_memory_s: float = 10.0
    # The closest point's Kalman filter (tracking.py): constant acceleration lags a recorded
    # reach about half as much as constant velocity (benchmarks/bench_tracking_lag.py).
    tracking_model: MotionModel = "constant_acceleration"
    tracking_jerk_sigma: float = 50.0  # m/s^3, the constant-acceleration model's
    tracking_accel_sigma: float = 3.0  # m/s^2, the constant-velocity model's


@dataclass(frozen=True)
class DepthCamera:
    camera_id: str
    intrinsics: CameraIntrinsics
    pose_cell_from_camera: NDArray[np.float64]
    background: BackgroundModel

    # The pinhole fields `project` reads.
    width = property(lambda self: self.intrinsics.width)
    height = property(lambda self: self.intrinsics.height)
    fx = property(lambda self: self.intrinsics.fx)
    fy = property(lambda self: self.intrinsics.fy)
    cx = property(lambda self: self.intrinsics.cx)
    cy = property(lambda self: self.intrinsics.cy)


@dataclass(frozen=True)
class HumanCluster:
    cluster_id: int
    points: NDArray[np.float32]
    temperatures_c: NDArray[np.float32]
    label: Label
    confidence: float


@dataclass(frozen=True)
class Perception:
    clusters: tuple[HumanCluster, ...]
    closest: ClosestPair | None
    closest_cluster_id: int
    closest_temperature_c: float | None
    tracked: TrackedPoint | None
    stage_ms: dict[str, float] = field(default_factory=dict)
    foreground_points: int = 0
    background_learned_px: int = 0  # hidden pixels whose background this frame set showed


class _Stopwatch:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.ms[stage] = self.ms.get(stage, 0.0) + (now - self._last) * 1e3
        self._last = now


class _UncoveredReadings:
    """Readings of one camera's hidden pixels, gathered while the robot is off them and
    nobody is near, until each pixel has enough to learn its background from."""

    needed = 3  # a median of three: a single reading's noise would read as foreground

    def __init__(self, pixels: int) -> None:
        self._count = np.zeros(pixels, np.uint8)
        self._readings = np.zeros((self.needed, pixels), np.uint16)

    def add(self, pixels: NDArray[np.intp], readings: NDArray[np.uint16]):
        """Add a reading of each pixel; the pixels that now have enough, with theirs (K, P)."""
        self._readings[self._count[pixels], pixels] = readings
        self._count[pixels] += 1
        ready = pixels[self._count[pixels] >= self.needed]
        self._count[ready] = 0
        return ready, self._readings[:, ready]


class PerceptionPipeline:
    def __init__(
        self,
        config: PerceptionConfig,
        cameras: dict[str, DepthCamera],
        thermal_camera: Pinhole | None = None,
        verdicts: VerdictBook | None = None,
        *,
        thermal_viewpoint: str | None = None,
    ) -> None:
        self.config = config
        self.cameras = dict(cameras)  # its own: learning a background replaces a camera
        self.thermal_camera = thermal_camera
        # The depth camera beside the thermal camera: the closest point's temperature counts
        # only where it sees that point itself (else the reading is of what hides it).
        self.thermal_viewpoint = thermal_viewpoint
        self.verdicts = verdicts or VerdictBook()
        self._ids = ClusterTracker(voxel_m=config.cluster_tolerance_m)
        self._tracker = ClosestPointTracker(
            motion_model=config.tracking_model, jerk_sigma=config.tracking_jerk_sigma,
            accel_sigma=config.tracking_accel_sigma,
        )  # fmt: skip
        # Boxes of the clusters the frame sets of the last `learn_memory_s` showed (their
        # points seen against a known background; any cluster, since the detector may miss a
        # worker who holds still), merged by second and place: the background the robot
        # hid at the fit is learned only an arm's reach (learn_clearance_m) outside them, so
        # that a hand behind where the robot stood, or someone who stepped there out of view,
        # is not learned as background. None before any frame set.
        self._people_seen: dict[tuple[int, ...], tuple[NDArray, NDArray]] | None = None
        self._uncovered: dict[str, _UncoveredReadings] = {}

    def add_camera(self, camera: DepthCamera) -> None:
        """Take a camera's frames in from the next frame set on (one that came up late)."""
        self.cameras[camera.camera_id] = camera
        self._uncovered.pop(camera.camera_id, None)

    def process(
        self,
        depth_mm: dict[str, NDArray[np.uint16]],
        spheres: NDArray[np.float64],
        sphere_link: NDArray[np.integer],
        time_s: float,
        temperature_c: NDArray[np.float32] | None = None,
    ) -> Perception:
        watch = _Stopwatch()
        points, uncovered, pixels = self._foreground_points(depth_mm, watch)
        learned = self._learn_uncovered(depth_mm, points, uncovered, pixels, spheres)
        count = len(points)
        # What the robot uncovered is no evidence of anyone, not being known yet: of the
        # points, those of a voxel seen against a known background by some camera are.
        known = points[~uncovered] if uncovered.any() else None
        watch.lap("learning")
        points = voxel_downsample(points, self.config.voxel_m) if count else points
        watch.lap("downsample")
        if len(points):
            points = points[remove_robot_points(points, spheres, self.config.robot_padding_m)]
        watch.lap("self_filter")
        clusters, every_cluster = self._clusters(points, spheres, time_s, watch)
        temps = self._temperatures(clusters, temperature_c)
        watch.lap("thermal")
        pair, owner = self._closest(temps, spheres, sphere_link, self.config.decoy_guard_m)
        watch.lap("closest")
        tracked, temperature = None, None
        if pair is not None:
            tracked = self._tracker.update(pair.human_point, time_s, owner.cluster_id)
            temperature = self._closest_temperature(owner, pair, depth_mm)
        else:
            self._tracker.reset()
        watch.lap("kalman")
        self._remember_people(time_s, self._seen_extent(points, every_cluster, known))
        watch.lap("learning")
        return Perception(
            tuple(temps), pair, owner.cluster_id if owner else -1, temperature, tracked,
            watch.ms, count, learned,
        )  # fmt: skip

    def _learn_uncovered(self, depth_mm: dict, points, uncovered, pixels, spheres) -> int:
        """Gather readings of the pixels the robot hid at the fit and has moved off (from
        the next frame set on, those with enough have the background learned), an arm's reach
        from whatever was seen in the last `learn_memory_s`; how many were learned. Until then
        what such a pixel shows is foreground: whoever is behind where the robot stood is
        seen. A reading beyond what was learned is uncovered in its turn."""
        if self._people_seen is None or not uncovered.any():
            return 0
        learned, start = 0, 0
        for camera_id, shown in pixels:
            mine = slice(start, start + len(shown))
            start += len(shown)
            here = uncovered[mine]
            if not here.any():
                continue
            seen = points[mine][here]
            free = remove_robot_points(seen, spheres, self.config.robot_padding_m)
            free &= self._clear_of_people(seen)
            frame, camera = depth_mm[camera_id], self.cameras[camera_id]
            gathered = self._uncovered.setdefault(camera_id, _UncoveredReadings(frame.size))
            taken = shown[here][free]
            ready, readings = gathered.add(taken, frame.reshape(-1)[taken])
            if len(ready):
                background = camera.background.learn(ready, readings)
                self.cameras[camera_id] = replace(camera, background=background)
                learned += len(ready)
        return learned

    def _clear_of_people(self, points) -> NDArray[np.bool_]:
        clear = np.ones(len(points), bool)
        reach = self.config.learn_clearance_m
        for low, high in (self._people_seen or {}).values():
            clear &= ~((points >= low - reach) & (points <= high + reach)).all(axis=1)
        return clear

    def _remember_people(self, time_s: float, boxes) -> None:
        """Keep the boxes, merged by second and by half-metre cell of their centre (a few
        dozen at most), for `learn_memory_s`."""
        if not math.isfinite(time_s):
            return
        seen = {} if self._people_seen is None else self._people_seen
        second = math.floor(time_s)
        for low, high in boxes:
            key = (second, *np.floor((low + high) / 2 / _MEMORY_CELL_M).astype(int).tolist())
            if key in seen:
                low, high = np.minimum(low, seen[key][0]), np.maximum(high, seen[key][1])
            seen[key] = (low, high)
        # Older ones are forgotten; so are those of a clock that stepped back.
        memory = self.config.learn_memory_s
        self._people_seen = {k: b for k, b in seen.items() if abs(time_s - k[0]) <= memory + 1}

    def _seen_extent(self, points, labels, known_points) -> list[tuple[NDArray, NDArray]]:
        """The box of every cluster's points seen against a known background (in a voxel of
        `known_points`; all of them when None), whatever the detector said of it and however
        small (of eps_fragment points or more) and far: a worker holding still may be shown
        not a person, and a hand seen alone is small."""
        known = np.ones(len(points), bool)
        if known_points is not None and len(points):
            known = in_voxels_of(points, known_points, self.config.voxel_m)
        boxes = []
        for k in range(int(labels.max(initial=-1)) + 1):
            members = points[(labels == k) & known]
            if len(members):
                boxes.append((members.min(axis=0), members.max(axis=0)))
        return boxes

    def _closest_temperature(self, owner: HumanCluster, pair: ClosestPair, depth_mm: dict):
        """The thermal reading at the closest point, or None (the FIS then takes skin): none
        there, or the point hidden from the thermal camera, as the depth camera beside it
        shows (a bar or the arm in front: its temperature is not the person's)."""
        reading = float(owner.temperatures_c[pair.point_index])
        camera = self.cameras.get(self.thermal_viewpoint or "")
        frame = depth_mm.get(self.thermal_viewpoint or "")
        if not np.isfinite(reading) or camera is None or frame is None:
            return None
        return reading if sees_point(pair.human_point, frame, camera) else None

    def _foreground_points(self, depth_mm: dict, watch: _Stopwatch):
        """The foreground points; which of them are of a pixel where the robot stood at the
        fit and has moved off (beyond its surface there: what it uncovered); and each
        camera's pixels (flat indices) the points are of, in order."""
        parts, uncovered, pixels = [], [], []
        for camera_id, camera in self.cameras.items():
            frame = depth_mm.get(camera_id)
            if frame is None:
                continue
            background = camera.background
            mask = foreground_mask(frame, background, self.config.eps_bs_m,
                                   noise_k=self.config.noise_k)  # fmt: skip
            shown = np.flatnonzero(mask)  # each with a reading: the mask has none without
            parts.append(
                points_of_pixels(frame, shown, camera.intrinsics, camera.pose_cell_from_camera)
            )
            beyond = np.zeros(len(shown), bool)
            if background.hides_any:
                limit = background.beyond_mm(self.config.eps_bs_m, self.config.noise_k)
                beyond = frame.reshape(-1)[shown] > limit.reshape(-1)[shown]
            uncovered.append(beyond)
            pixels.append((camera_id, shown))
        watch.lap("foreground")
        if not parts:
            return np.zeros((0, 3), np.float32), np.zeros(0, bool), pixels
        return np.vstack(parts), np.concatenate(uncovered), pixels

    def _clusters(self, points, spheres, time_s: float, watch: _Stopwatch):
        """The person candidates, and the labels of every cluster of eps_fragment points or
        more, by decreasing size (-1 for the rest)."""
        if len(points) == 0:
            self._ids.update(points, np.zeros(0, np.int32))
            watch.lap("clustering")
            return [], np.zeros(0, np.int32)
        config = self.config
        every = euclidean_clusters(points, config.cluster_tolerance_m,
                                   min(config.eps_fragment, config.eps_worker))  # fmt: skip
        labels = self._candidate_labels(points, spheres, every)
        ids = self._ids.update(points, labels)
        watch.lap("clustering")
        self.verdicts.forget(set(self._ids.live_ids))
        clusters = []
        for k, cluster_id in enumerate(ids):
            members = points[labels == k]
            label, confidence = self.verdicts.label(int(cluster_id), time_s, members)
            clusters.append(HumanCluster(int(cluster_id), members,
                                         np.full(len(members), np.nan, np.float32), label,
                                         confidence))  # fmt: skip
        return clusters, every

    def _candidate_labels(self, points, spheres, labels) -> NDArray[np.int32]:
        """Cluster labels 0..K-1 of the person candidates: the clusters of eps_worker points or
        more, by decreasing size, then the fragments within the decoy guard; -1 for the rest."""
        config = self.config
        sizes = np.bincount(labels[labels >= 0])  # decreasing: the clusters come by size
        candidate = sizes >= config.eps_worker
        in_fragment = labels >= int(candidate.sum())
        if in_fragment.any():
            gaps = np.full(len(sizes), np.inf)
            np.minimum.at(gaps, labels[in_fragment], robot_gaps(points[in_fragment], spheres))
            candidate |= gaps <= config.decoy_guard_m
        renumbered = np.full(len(sizes) + 1, NOISE, np.int32)  # the last entry: label -1
        renumbered[:-1][candidate] = np.arange(int(candidate.sum()), dtype=np.int32)
        return renumbered[labels]

    def _temperatures(self, clusters, temperature_c) -> list[HumanCluster]:
        if temperature_c is None or self.thermal_camera is None:
            return clusters
        return [
            HumanCluster(
                c.cluster_id,
                c.points,
                temperatures_at(c.points, temperature_c, self.thermal_camera),
                c.label,
                c.confidence,
            )
            for c in clusters
        ]

    @staticmethod
    def _closest(
        clusters, spheres, sphere_link, decoy_guard_m: float
    ) -> tuple[ClosestPair | None, HumanCluster | None]:
        """The closest pair over the people, and over anything within the decoy guard."""
        best, owner = None, None
        for cluster in clusters:
            pair = closest_pair(cluster.points, spheres, sphere_link)
            if pair is None or (cluster.label == "not_person" and pair.distance_m > decoy_guard_m):
                continue
            if best is None or pair.distance_m < best.distance_m:
                best, owner = (pair if best is None else pair.nearer(best)), cluster
            else:
                best = best.nearer(pair)
        return best, owner
