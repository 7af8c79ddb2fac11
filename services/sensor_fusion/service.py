"""The sensor fusion node: frames and robot state in, people and the closest pair out.

Consumes `sensors/{camera}/depth` and `sensors/{camera}/info` of every depth camera,
`sensors/{thermal}/thermal`, and `robot/state`; produces `perception/humans` (the clusters'
downsampled points with temperatures, stable ids and labels) and `perception/closest` (the
closest human-robot pair, raw and Kalman-tracked) for every frame set.

Fails towards a stopped robot: until every depth camera has a background model nothing is
published (the safety FIS then times out and stops the robot), and a frame set without a
robot state close to it in time publishes no closest pair either. The person detector runs
in its own thread on the newest frame set and only leaves verdicts; a cluster it has not
recently shown to be something else is a person.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common import keys
from common.camera import CameraIntrinsics
from common.codec import CodecError, decode
from common.messages import (
    CameraInfo,
    ClosestPoints,
    DepthFrame,
    HumanClusters,
    RobotState,
    ThermalFrame,
)
from common.robot_model import joints_moved_on, sia5d
from common.runtime import ServiceRuntime, ThrottledLog
from services.sensor_fusion.person_check import (
    DEFAULT_WEIGHTS,
    CheckJob,
    PersonCheck,
    PersonCheckWorker,
)
from services.sensor_fusion.pipeline import (
    DepthCamera,
    Perception,
    PerceptionConfig,
    PerceptionPipeline,
    robot_pixels,
    thin_points,
)
from services.sensor_fusion.segmentation import BackgroundModel, unseen_background_fraction
from services.sensor_fusion.settings import SensorFusionSettings
from services.sensor_fusion.tracking import robot_motion
from services.sensor_fusion.validation import VerdictBook

log = logging.getLogger(__name__)
SERVICE = "sensor_fusion"
SAVE_LEARNED_S = 10.0  # a background learned as the robot moves is saved at most this often
# A robot state farther than this from the frames is too far off (the safety FIS's own
# robot-state timeout): the robot's spheres would be where it was, not where it is.
MAX_ROBOT_STATE_GAP_S = 0.05
STALE_CAMERA_S = 0.5
# Frames this much older than the last frame set mean a clock step, not a late frame.
CLOCK_STEP_S = 1.0
INFO_RETRY_S = 1.0  # ask again for missing camera info at most this often


@dataclass(frozen=True)
class RobotAtCapture:
    state: RobotState
    q: np.ndarray  # the state's joints moved on to the capture
    spheres: np.ndarray  # the link spheres (N, 4) there


class SensorFusion:
    def __init__(self, runtime: ServiceRuntime, settings: SensorFusionSettings) -> None:
        self._runtime = runtime
        self._settings = settings
        self._throttled = ThrottledLog(log)
        self._config = PerceptionConfig(
            eps_bs_m=settings.eps_bs_m, voxel_m=settings.voxel_m,
            cluster_tolerance_m=settings.cluster_tolerance_m, eps_worker=settings.eps_worker,
            eps_fragment=settings.eps_fragment,
            robot_padding_m=settings.robot_padding_m, decoy_guard_m=settings.decoy_guard_m,
            tracking_model=settings.tracking_model,
            tracking_jerk_sigma=settings.tracking_jerk_sigma,
            tracking_accel_sigma=settings.tracking_accel_sigma,
        )  # fmt: skip
        self._infos: dict[str, CameraInfo] = {}  # taken in by the work loop
        self._announced: dict[str, CameraInfo] = {}  # the newest of each camera, as heard
        self._info_changed: list[str] = []  # cameras in use whose calibration changed
        self._frames: dict[str, DepthFrame] = {}
        self._thermal: ThermalFrame | None = None
        self._states: deque[RobotState] = deque(maxlen=64)
        self._capture: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}  # (depth, spheres)
        self._deferred: dict[str, str] = {}  # camera -> why its background waits
        self._backgrounds: dict[str, BackgroundModel] = {}
        self._saved_at: dict[str, float] = {}  # monotonic time of each camera's last save
        self._unsaved: set[str] = set()  # cameras whose background learned more since
        self._saver: threading.Thread | None = None  # saving a learned background
        self._pipeline: PerceptionPipeline | None = None
        self._last_set_ns = -1
        self._info_asked_at = -math.inf
        self._arrived = threading.Event()
        self._model = sia5d()
        self._person_check: PersonCheckWorker | None = None
        self._last_check_ns = -(1 << 62)
        self._detector_note = "person detector starts with the first frame set"
        cell = settings.cell
        runtime.subscribe(keys.all_camera_info(cell), CameraInfo, "camera_info", self._on_info)
        runtime.subscribe(keys.all_depth(cell), DepthFrame, "depth", self._on_depth)
        runtime.subscribe(keys.all_thermal(cell), ThermalFrame, "thermal", self._on_thermal)
        runtime.subscribe(keys.robot_state(cell), RobotState, "robot_state", self._states.append)
        self._humans_pub = runtime.publisher(keys.humans(cell), "humans")
        self._closest_pub = runtime.publisher(keys.closest(cell), "closest", express=True,
                                              block=settings.clock == "lockstep")  # fmt: skip
        self._query_camera_info()
        runtime.add_status(self._status_details)
        runtime.set_notes(self._notes)

    # -- inputs (zenoh threads: store and signal only) -----------------------------------------

    def _on_info(self, info: CameraInfo) -> None:
        self._announced[info.camera] = info

    def _on_depth(self, frame: DepthFrame) -> None:
        self._frames[frame.camera] = frame
        self._arrived.set()

    def _on_thermal(self, frame: ThermalFrame) -> None:
        if frame.camera == self._settings.thermal_camera:
            self._thermal = frame

    def _query_camera_info(self) -> None:
        self._info_asked_at = time.monotonic()
        replies = self._runtime.session.get(keys.all_camera_info(self._settings.cell), timeout=2.0)
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                self._on_info(decode(CameraInfo, reply.ok.payload.to_bytes()))
            except CodecError as exc:
                self._throttled.warning("info", "bad camera info reply: %s", exc)

    # -- the work loop ------------------------------------------------------------------------

    def run(self) -> None:
        stop = self._runtime.stop_event
        try:
            while not stop.is_set():
                if not self._arrived.wait(0.1):
                    continue
                self._arrived.clear()
                try:
                    self.step()
                except Exception:
                    self._runtime.counters.add("step_errors")
                    self._throttled.warning("step", "error processing a frame set", exc_info=True)
        finally:
            if self._person_check is not None:
                self._person_check.close()

    def step(self) -> Perception | None:
        frame_set = self._frame_set()
        if frame_set is None:
            return None
        if not self._ready(frame_set):
            return None
        with self._runtime.processing():
            return self._process(frame_set)

    def _depth_cameras(self) -> list[str]:
        return sorted(c for c, info in list(self._infos.items()) if info.kind == "depth")

    def _take_in_camera_info(self) -> None:
        """Take in the info announced for cameras not in use yet. A camera in use whose
        calibration (kind, intrinsics, pose) is announced changed is named: its points
        would be placed by one calibration and its pixels read by another, so nothing is
        published until a restart takes the new one in."""
        changed = []
        for camera, info in list(self._announced.items()):
            known = self._infos.get(camera)
            if known is None or not self._in_use(camera):
                self._infos[camera] = info
            elif not _same_calibration(known, info):
                changed.append(camera)
        self._info_changed = sorted(changed)

    def _in_use(self, camera: str) -> bool:
        pipeline = self._pipeline
        return pipeline is not None and (
            camera in pipeline.cameras or self._infos[camera].kind == "thermal"
        )

    def _frame_set(self) -> dict[str, DepthFrame] | None:
        """The newest depth frames that belong together, once per frame set."""
        self._take_in_camera_info()
        if self._info_changed:
            self._runtime.counters.add("frame_sets_camera_info_changed")
            self._throttled.warning("info_changed", "camera info of %s changed while in use: "
                                    "no closest pair published until sensor fusion restarts "
                                    "and takes it in", ", ".join(self._info_changed))  # fmt: skip
            return None
        unknown = self._cameras_without_info()
        if unknown:
            # A camera sending frames without its info (a lost info message) is a camera
            # whose view cannot be used: nothing is published until its info comes.
            self._runtime.counters.add("frame_sets_without_camera_info")
            self._throttled.warning("no_info", "frames from %s without camera info: no "
                                    "closest pair published, asking again",
                                    ", ".join(sorted(unknown)))  # fmt: skip
            if time.monotonic() - self._info_asked_at > INFO_RETRY_S:
                self._query_camera_info()
            return None
        frames = {c: f for c, f in self._frames.items() if c in self._depth_cameras()}
        if not frames:
            return None
        newest = max(f.source_stamp_ns for f in frames.values())
        if newest <= self._last_set_ns - CLOCK_STEP_S * 1e9:
            # The last set's stamp is out of reach: one frame was stamped ahead (a camera's
            # clock stepped) or the clocks stepped back. Waiting for it would be silence
            # for good; the tracker restarts on the step.
            self._runtime.counters.add("frame_sets_after_clock_step")
            self._throttled.warning("clock_step", "frames %.1f s older than the last frame "
                                    "set: a clock step; taking frames from now on",
                                    (self._last_set_ns - newest) / 1e9)  # fmt: skip
            self._last_set_ns = -1
        if newest <= self._last_set_ns:
            return None
        tolerance = self._settings.frame_set_tolerance_s * 1e9
        members = {c: f for c, f in frames.items() if newest - f.source_stamp_ns <= tolerance}
        missing = set(self._depth_cameras()) - set(members)
        # A camera whose frame of this set may still be on its way is waited for; one that
        # has been silent for a while (or never sent) is left out of the set.
        stale_ns = STALE_CAMERA_S * 1e9
        waiting = {c for c in missing if c in self._frames
                   and newest - self._frames[c].source_stamp_ns <= stale_ns}  # fmt: skip
        if waiting:
            return None
        self._last_set_ns = newest
        misshapen = self._misshapen(members)
        if misshapen:
            # Pixels that do not fit their camera's intrinsics are read in the wrong place,
            # and against a background of one shape a frame of another is no view of it.
            self._runtime.counters.add("frame_sets_wrong_shape")
            self._throttled.warning("shape", "frames unlike their camera info (%s): no closest "
                                    "pair published", misshapen)  # fmt: skip
            return None
        if missing:
            # Part of the cell unseen is missing sensor data: nothing is published, and the
            # safety FIS, hearing no closest pair within its timeout, stops the robot.
            self._runtime.counters.add("frame_sets_incomplete")
            self._throttled.warning("incomplete", "incomplete frame set (%s): no closest "
                                    "pair published", self._silence(missing, newest))  # fmt: skip
            return None
        return members

    def _misshapen(self, frames: dict[str, DepthFrame]) -> str:
        """The frames whose shape is not their camera info's, for the log; '' when none."""
        return ", ".join(
            f"{camera} {frame.depth_mm.shape[1]}x{frame.depth_mm.shape[0]}, info "
            f"{self._infos[camera].width}x{self._infos[camera].height}"
            for camera, frame in sorted(frames.items())
            if frame.depth_mm.shape != _shape_of(self._infos[camera])
        )  # fmt: skip

    def _cameras_without_info(self) -> set[str]:
        """Cameras sending frames without their info; one silent for `STALE_CAMERA_S` since
        (a stray sample, a retired camera) is forgotten, not waited for."""
        frames = dict(self._frames)
        newest = max((f.source_stamp_ns for f in frames.values()), default=0)
        unknown = set()
        for camera in frames.keys() - self._infos.keys():
            if newest - frames[camera].source_stamp_ns > STALE_CAMERA_S * 1e9:
                log.warning("forgetting camera %s: it sent frames without camera info and "
                            "has been silent for over %.1f s", camera, STALE_CAMERA_S)  # fmt: skip
                self._frames.pop(camera, None)
            else:
                unknown.add(camera)
        return unknown

    def _silence(self, cameras: set[str], now_ns: int) -> str:
        """How long each camera has been silent, for the log: a camera announced that never
        sent a frame holds the robot stopped until it does."""
        return ", ".join(
            f"no frame yet from {c}" if c not in self._frames
            else f"{c} silent for {(now_ns - self._frames[c].source_stamp_ns) / 1e9:.1f} s"
            for c in sorted(cameras)
        )  # fmt: skip

    def _ready(self, frames: dict[str, DepthFrame]) -> bool:
        """Whether every camera of the set is in the pipeline; captures and fits the missing
        backgrounds."""
        missing = [c for c, f in frames.items() if c not in self._backgrounds
                   and not self._load_background(c, f.depth_mm.shape)]  # fmt: skip
        self._take_in_backgrounds()
        checked = bool(missing) and self._pipeline is not None
        if checked and self._wait_for_empty_cell(frames, missing):
            return False
        for camera in missing:
            self._capture_background(camera, frames[camera])
        self._take_in_backgrounds()
        # A set the check ran the pipeline on is not run again (its tracker would see dt = 0).
        pipeline = self._pipeline
        return not checked and pipeline is not None and all(c in pipeline.cameras for c in frames)

    def _take_in_backgrounds(self) -> None:
        """The pipeline, from the first background on; a camera joins once it has one."""
        if self._pipeline is None:
            if self._backgrounds:
                self._pipeline = self._build_pipeline()
            return
        for camera in self._backgrounds.keys() - self._pipeline.cameras.keys():
            log.info("camera %s joins the pipeline", camera)
            self._pipeline.add_camera(self._depth_camera(camera))

    def _wait_for_empty_cell(self, frames: dict[str, DepthFrame], missing: list[str]) -> bool:
        """Whether the missing backgrounds must wait: they would be fitted on the live cell (a
        camera up late, a model lost on a restart), and a worker captured into one would be
        unseen by that camera from then on. The cameras already running must see nobody; a
        person seen by none of them is beyond this check."""
        reason = self._reason_to_wait(frames)
        self._deferred = {} if reason is None else dict.fromkeys(missing, reason)
        if reason is None:
            return False
        for camera in missing:
            self._capture[camera] = []
        self._runtime.counters.add("frame_sets_background_deferred")
        self._throttled.warning("deferred", "background of %s deferred: %s", ", ".join(missing),
                                reason)  # fmt: skip
        return True

    def _reason_to_wait(self, frames: dict[str, DepthFrame]) -> str | None:
        perceived = self._perceive(frames)
        if perceived is None:
            return (
                "the cameras running cannot vouch for an empty cell (no robot state "
                "near the frames, or a camera blind)"
            )
        result, _, stamp_ns, heat = perceived
        self._submit_person_check(result, frames, heat, stamp_ns)
        people = sum(cluster.label != "not_person" for cluster in result.clusters)
        if not people:
            return None
        return f"{people} person candidate(s) seen by {', '.join(sorted(self._pipeline.cameras))}"

    def _background_path(self, camera: str) -> Path:
        return self._settings.background_dir / self._settings.cell / f"{camera}.npz"

    def _load_background(self, camera: str, shape: tuple[int, int]) -> bool:
        path = self._background_path(camera)
        if camera in self._capture or not path.exists():
            return False
        try:
            self._backgrounds[camera] = BackgroundModel.load(path, camera_id=camera, shape=shape)
        except Exception as exc:  # a truncated or corrupt file raises whatever numpy meets
            log.warning("cannot use %s (%s: %s): capturing a new background", path,
                        type(exc).__name__, exc)  # fmt: skip
            self._capture[camera] = []
            return False
        log.info("background of %s loaded from %s", camera, path)
        return True

    def _capture_background(self, camera: str, frame: DepthFrame) -> None:
        """Gather the camera's frames with the robot's spheres at each, and fit once there
        are enough, leaving out the pixels the robot fills in each (the robot is no
        background). The pixels are told at the fit, not as frames come: a capture that
        took longer would let the cell change under it (a worker walking in)."""
        spheres = self._robot_spheres_at(frame.source_stamp_ns)
        if spheres is None:
            self._runtime.counters.add("background_frames_without_robot_state")
            self._throttled.warning("capture_robot", "background of %s: no robot state near "
                                    "the frame, which is not captured", camera)  # fmt: skip
            return
        captured = self._capture.setdefault(camera, [])
        depth_mm = frame.depth_mm
        if captured and captured[0][0].shape != depth_mm.shape:
            log.warning("frames of %s changed shape from %s to %s: capturing its background "
                        "again", camera, captured[0][0].shape, depth_mm.shape)  # fmt: skip
            captured.clear()
        captured.append((np.array(depth_mm), spheres))
        if len(captured) < self._settings.background_frames:
            return
        info = self._infos[camera]
        intrinsics = CameraIntrinsics.from_camera_info(info)
        pose = np.asarray(info.pose_cell_from_camera)
        padding = self._config.robot_padding_m
        depths = [depth for depth, _ in captured]
        robots = [robot_pixels(depth, intrinsics, pose, spheres, padding)
                  for depth, spheres in captured]  # fmt: skip
        self._backgrounds[camera] = BackgroundModel.fit(depths, camera, robot_pixels=robots)
        del self._capture[camera]
        hidden = int(self._backgrounds[camera].hidden.sum())
        log.info("background of %s fitted on %d frames; the robot hid %d pixels of it, "
                 "learned as it moves off them", camera, len(captured), hidden)  # fmt: skip
        self._save_background(camera)

    def _keep_learned(self, pixels: int) -> None:
        """Take in the background the pipeline learned where the robot stood at the fit."""
        self._runtime.counters.add("background_pixels_learned", pixels)
        for camera, depth_camera in self._pipeline.cameras.items():
            if depth_camera.background is not self._backgrounds.get(camera):
                self._backgrounds[camera] = depth_camera.background
                self._unsaved.add(camera)

    def _save_learned(self) -> None:
        """Save what was learned, at most every `SAVE_LEARNED_S` and one camera at a time, in
        a thread of its own (writing a model takes milliseconds): a restart then need not
        learn it again."""
        if self._saver is not None and self._saver.is_alive():
            return
        now = time.monotonic()
        due = [c for c in self._unsaved if now - self._saved_at.get(c, -math.inf) >= SAVE_LEARNED_S]
        if due:
            self._unsaved.discard(due[0])
            self._saver = threading.Thread(target=self._save_background, args=(due[0],),
                                           name="background-save", daemon=True)  # fmt: skip
            self._saver.start()

    def _robot_spheres_at(self, stamp_ns: int) -> np.ndarray | None:
        """The robot's link spheres at the instant; None without a robot state near it."""
        state = self._robot_state_near(stamp_ns)
        return None if state is None else self._robot_at(state, stamp_ns)[1]

    def _save_background(self, camera: str) -> None:
        path = self._background_path(camera)
        self._saved_at[camera] = time.monotonic()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._backgrounds[camera].save(path)
        except OSError as exc:
            # The model is in use; a restart will have to capture it again.
            self._throttled.warning("save", "background of %s not saved (%s)", camera, exc)
            return
        log.info("background of %s saved to %s", camera, path)

    def _depth_camera(self, camera: str) -> DepthCamera:
        info = self._infos[camera]
        return DepthCamera(
            camera, CameraIntrinsics.from_camera_info(info),
            np.asarray(info.pose_cell_from_camera), self._backgrounds[camera],
        )  # fmt: skip

    def _build_pipeline(self) -> PerceptionPipeline:
        cameras = {c: self._depth_camera(c) for c in self._backgrounds}
        thermal = self._infos.get(self._settings.thermal_camera)
        verdicts = VerdictBook()
        self._start_person_check(thermal, verdicts)
        viewpoint = thermal.mounted_with if thermal is not None else None
        return PerceptionPipeline(self._config, cameras, thermal, verdicts,
                                  thermal_viewpoint=viewpoint)  # fmt: skip

    def _start_person_check(self, thermal: CameraInfo | None, verdicts: VerdictBook) -> None:
        weights = self._settings.detector_weights or DEFAULT_WEIGHTS
        if not self._settings.detector:
            self._detector_note = "person detector off: every cluster counts as a person"
        elif thermal is None or thermal.mounted_with not in self._infos:
            self._detector_note = "no thermal camera beside a depth camera: no person detector"
        elif not weights.exists():
            self._detector_note = f"no detector weights at {weights}: every cluster is a person"
        else:
            depth_camera = self._infos[thermal.mounted_with]
            check = PersonCheck(weights, depth_camera, thermal, verdicts)
            self._person_check = PersonCheckWorker(check)
            self._detector_note = ""
            log.info("person detector running on %s + %s", thermal.camera, depth_camera.camera)
            return
        log.warning("%s", self._detector_note)

    def _robot_state_near(self, stamp_ns: int) -> RobotState | None:
        states = list(self._states)
        if not states:
            return None
        best = min(states, key=lambda s: abs(s.stamp_ns - stamp_ns))
        return best if abs(best.stamp_ns - stamp_ns) <= MAX_ROBOT_STATE_GAP_S * 1e9 else None

    def _perceive(
        self, frames: dict[str, DepthFrame]
    ) -> tuple[Perception, RobotState, int, np.ndarray | None] | None:
        """The pipeline's result on a frame set, with the robot state, stamp and heat it used;
        None without a robot state close in time."""
        oldest = min(f.source_stamp_ns for f in frames.values())
        state = self._robot_state_near(oldest)
        if state is None:
            self._runtime.counters.add("frame_sets_without_robot_state")
            self._throttled.warning("robot", "no robot state near the frames: nothing published")
            return None
        blind = self._blind_cameras(frames)
        if blind:
            # No foreground is not nobody when the camera no longer sees the cell.
            self._runtime.counters.add("frame_sets_camera_blind")
            self._throttled.warning("blind", "%s: nothing published", blind)
            return None
        heat = self._heat_near(oldest)
        q, spheres = self._robot_at(state, oldest)
        result = self._pipeline.process(
            {c: f.depth_mm for c, f in frames.items()},
            spheres, np.asarray(state.sphere_link), oldest / 1e9, heat,
        )  # fmt: skip
        if result.background_learned_px:
            self._keep_learned(result.background_learned_px)
        return result, RobotAtCapture(state, q, spheres), oldest, heat

    def _heat_near(self, stamp_ns: int) -> np.ndarray | None:
        """The thermal image of the frames' instant; None (temperatures unknown, which the
        safety FIS takes for skin) without one, or with one unlike its camera info."""
        thermal = self._thermal
        if thermal is None or abs(thermal.source_stamp_ns - stamp_ns) > 0.05e9:
            return None
        info = self._infos.get(thermal.camera)
        if info is None:  # nor a thermal camera in the pipeline
            return None
        if thermal.temperature_c.shape != _shape_of(info):
            self._runtime.counters.add("thermal_frames_wrong_shape")
            self._throttled.warning("thermal_shape", "thermal frame of %s unlike its camera "
                                    "info: temperatures unknown", thermal.camera)  # fmt: skip
            return None
        return thermal.temperature_c

    def _blind_cameras(self, frames: dict[str, DepthFrame]) -> str:
        """Why cameras of the set cannot vouch for an empty view, or ''."""
        limit = self._settings.max_unseen_background
        found = []
        for camera, frame in frames.items():
            background = self._backgrounds.get(camera)
            if background is None:
                continue
            share = unseen_background_fraction(frame.depth_mm, background, self._config.eps_bs_m,
                                               noise_k=self._config.noise_k)  # fmt: skip
            if share > limit:
                found.append(f"{camera} no longer shows {share:.0%} of its background (no "
                             "reading, or beyond it): covered, blind or misreading")  # fmt: skip
        return "; ".join(found)

    def _robot_at(self, state: RobotState, stamp_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The joints and link spheres at the capture: the state moved on by its joint
        velocities over the gap between them, so the closest pair is to the robot as the
        frames show it, not as it was up to `MAX_ROBOT_STATE_GAP_S` before."""
        q, spheres = np.asarray(state.q), np.asarray(state.link_spheres)
        q_at = joints_moved_on(q, state.q_dot, (stamp_ns - state.stamp_ns) / 1e9)
        if q_at is None:
            return q, spheres
        mounted = self._model.mounted_as(q, state.tcp_pose)
        if not mounted.describes(q, spheres[:, :3]):
            # Another robot, another tool frame: its own spheres, as old as the state.
            self._runtime.counters.add("robot_states_unlike_model")
            self._throttled.warning("unlike_model", "the robot state's link spheres are not the "
                                    "model's where its tool frame puts it: used as sent, not "
                                    "moved on to the frames' instant")  # fmt: skip
            return q, spheres
        return q_at, np.column_stack([mounted.link_spheres(q_at)[0], spheres[:, 3]])

    def _process(self, frames: dict[str, DepthFrame]) -> Perception | None:
        perceived = self._perceive(frames)
        if perceived is None:
            return None
        result, robot, oldest, heat = perceived
        # The source stamp is the capture of the oldest camera frame used (latency is
        # measured from it); the robot state is matched to it, within MAX_ROBOT_STATE_GAP_S.
        # The closest pair goes first: the safety FIS waits for it, the predictor does not.
        self._closest_pub.put(self._closest_message(result, robot, oldest))
        self._humans_pub.put(self._humans_message(result, oldest))
        self._submit_person_check(result, frames, heat, oldest)
        self._save_learned()  # after the messages, in its own thread: a file write is slow
        return result

    def _submit_person_check(self, result: Perception, frames, heat, stamp_ns: int) -> None:
        thermal = self._infos.get(self._settings.thermal_camera)
        if self._person_check is None or heat is None or not result.clusters:
            return
        since_ns = stamp_ns - self._last_check_ns
        if 0 <= since_ns < self._settings.detector_interval_s * 1e9:  # < 0: a clock step back
            return
        self._last_check_ns = stamp_ns
        depth = frames.get(thermal.mounted_with)
        if depth is None:
            return
        clusters = {c.cluster_id: c.points for c in result.clusters}
        self._person_check.submit(CheckJob(stamp_ns / 1e9, heat, depth.depth_mm, clusters))

    # -- messages -----------------------------------------------------------------------------

    def _header(self, publisher, source_stamp_ns: int) -> dict:
        return {"cell": self._settings.cell, "seq": publisher.next_seq(),
                "stamp_ns": time.time_ns(), "source_stamp_ns": source_stamp_ns}  # fmt: skip

    def _humans_message(self, result: Perception, source: int) -> HumanClusters:
        points, temps, index = [], [], []
        for i, cluster in enumerate(result.clusters):
            keep = thin_points(cluster.points, self._settings.message_voxel_m)
            points.append(cluster.points[keep])
            temps.append(cluster.temperatures_c[keep])
            index.append(np.full(len(keep), i, np.int32))
        return HumanClusters(
            **self._header(self._humans_pub, source),
            points=np.vstack(points) if points else np.zeros((0, 3), np.float32),
            temperatures_c=np.concatenate(temps) if temps else np.zeros(0, np.float32),
            point_cluster=np.concatenate(index) if index else np.zeros(0, np.int32),
            ids=tuple(c.cluster_id for c in result.clusters),
            labels=tuple(c.label for c in result.clusters),
            confidences=tuple(c.confidence for c in result.clusters),
        )

    def _closest_message(self, result: Perception, robot: RobotAtCapture, source: int):
        header = self._header(self._closest_pub, source)
        zero3, pair, tracked = np.zeros(3), result.closest, result.tracked
        if pair is None or tracked is None:
            # Nobody but the robot in view: `present` is False and the distance means nothing.
            return ClosestPoints(
                **header, present=False, human_point=zero3, robot_point=zero3, distance_m=0.0,
                link_index=-1, cluster_id=-1, human_temperature_c=None, tracked_point=zero3,
                tracked_velocity=zero3, tracked_covariance=np.eye(6), robot_point_velocity=zero3,
            )  # fmt: skip
        state = robot.state
        model = self._model.mounted_as(state.q, state.tcp_pose)
        motion = robot_motion(model, robot.q, state.q_dot, robot.spheres,
                              np.asarray(state.sphere_link), pair)  # fmt: skip
        return ClosestPoints(
            **header, present=True, human_point=pair.human_point, robot_point=pair.robot_point,
            distance_m=max(0.0, pair.distance_m), link_index=pair.link_index,
            cluster_id=result.closest_cluster_id, human_temperature_c=result.closest_temperature_c,
            tracked_point=tracked.position, tracked_velocity=tracked.velocity,
            tracked_covariance=tracked.covariance, robot_point_velocity=motion.point_velocity,
            robot_applied_k=state.applied_k, robot_state_stamp_ns=state.stamp_ns,
            sphere_gaps_m=motion.sphere_gaps, sphere_approach_m_s=motion.sphere_approach,
        )  # fmt: skip

    # -- status -------------------------------------------------------------------------------

    def _status_details(self) -> dict[str, float | int | str | None]:
        check = self._person_check
        return {
            "cameras": ",".join(self._depth_cameras()),
            "backgrounds": ",".join(sorted(self._backgrounds)),
            "pipeline_cameras": ",".join(sorted(self._pipeline.cameras if self._pipeline else ())),
            "detector_frames_checked": None if check is None else check.checked,
            # Where the robot stood at the fit and has not yet been seen off: a reading
            # beyond its surface there is taken for a person.
            "background_hidden_px": sum(
                int(b.unlearned.sum()) for b in list(self._backgrounds.values())
            ),
        }

    def _notes(self) -> tuple[str, ...]:
        # Called from a query thread while the work loop and callbacks add keys: copies.
        notes = [self._detector_note] if self._detector_note else []
        deferred = dict(self._deferred)
        needed = self._settings.background_frames
        for camera, frames in list(self._capture.items()):
            if camera in deferred:
                notes.append(f"background of {camera} deferred: {deferred[camera]}; it is "
                             "captured once the cameras already running see nobody")  # fmt: skip
            else:
                notes.append(f"capturing the background of {camera} ({len(frames)}/{needed} "
                             "frames): keep the cell empty")  # fmt: skip
        if not self._announced:
            notes.append("no camera info received yet")
        if self._info_changed:
            notes.append(
                f"camera info of {', '.join(self._info_changed)} changed while in use: "
                "restart sensor fusion to take it in (no closest pair published)"
            )
        never = [c for c in self._depth_cameras() if c not in self._frames]
        if never and self._frames:
            notes.append(f"no frame yet from {', '.join(never)}: no closest pair is published "
                         "(the robot is held stopped) until it sends")  # fmt: skip
        return tuple(notes)


def _shape_of(info: CameraInfo) -> tuple[int, int]:
    return info.height, info.width


def _same_calibration(a: CameraInfo, b: CameraInfo) -> bool:
    """Whether two announcements of a camera describe it alike (headers aside)."""
    fields = ("kind", "model", "width", "height", "fx", "fy", "cx", "cy", "min_range_m",
              "max_range_m", "rate_hz", "mounted_with")  # fmt: skip
    return all(getattr(a, f) == getattr(b, f) for f in fields) and np.array_equal(
        a.pose_cell_from_camera, b.pose_cell_from_camera
    )
