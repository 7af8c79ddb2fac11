"""The workcell simulator node: the cell the cameras see.

Consumes `hrc/{cell}/robot/state` (the robot's link spheres, to render it) and, in lockstep
with `--lockstep-await-override`, `hrc/{cell}/safety/override`. Produces, per frame set,
`sensors/{camera}/depth` for each depth camera, `sensors/{camera}/thermal`, and
`sim/truth`; `sensors/{camera}/info` is published at start and answered as a queryable; in
lockstep it also produces the `sim/clock` tick that the robot bridge advances on, and its
frames wait on congestion rather than being dropped (each frame set's override is awaited).
"""

from __future__ import annotations

import logging
import time

import numpy as np
import zenoh

from common import keys
from common.codec import encode
from common.messages import (
    CameraInfo,
    DepthFrame,
    ReachStart,
    RobotState,
    SimClock,
    SimTruth,
    SpeedOverride,
    ThermalFrame,
)
from common.robot_model import joints_moved_on, sia5d
from common.runtime import ServiceRuntime, ThrottledLog
from services.workcell_sim.cameras import CameraSpec
from services.workcell_sim.motion import motion_source
from services.workcell_sim.settings import WorkcellSimSettings
from services.workcell_sim.world import KEYPOINT_NAMES, FrameSet, RobotGeometry, Workcell

log = logging.getLogger(__name__)
SERVICE = "workcell_sim"
CAMERA_MODELS = {
    "kinect": "Kinect v2-like ToF depth camera",
    "realsense": "RealSense D435-like stereo depth camera",
    "thermal": "Optris PI 450-like thermal camera",
}
# In lockstep, how long an answer to a tick is awaited before the tick is sent again.
LOCKSTEP_RESEND_S = 0.5


def camera_info(cell: str, camera: CameraSpec, seq: int, stamp_ns: int, mounted_with=None):
    k = camera.intrinsics
    return CameraInfo(
        cell=cell, seq=seq, stamp_ns=stamp_ns, source_stamp_ns=stamp_ns,
        camera=camera.camera_id, kind=camera.kind,
        model=CAMERA_MODELS.get(camera.camera_id, camera.camera_id),
        width=k.width, height=k.height, fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy,
        pose_cell_from_camera=camera.pose_cell_from_camera,
        min_range_m=camera.min_range_m, max_range_m=camera.max_range_m,
        rate_hz=camera.rate_hz, mounted_with=mounted_with,
    )  # fmt: skip


class WorkcellSim:
    """Wires the simulated cell to the bus."""

    def __init__(self, runtime: ServiceRuntime, settings: WorkcellSimSettings, motion=None) -> None:
        self._runtime = runtime
        self._settings = settings
        if motion is None and settings.worker:
            motion = motion_source(settings)
        self._motion = motion
        self._world = Workcell(self._motion, seed=settings.seed, decoys=settings.decoys)
        self._robot_model = sia5d()
        self._good_state: RobotState | None = None
        self._throttled = ThrottledLog(log)
        self._period_ns = round(1e9 / settings.frame_rate_hz)
        self._step = 0
        self._start_ns = time.time_ns()
        self._last_frame_stamp_ns = -1
        cell = settings.cell
        cameras = self._world.rig
        # In lockstep every frame set is awaited (its override), so none may be dropped.
        block = settings.clock == "lockstep"
        self._depth_pubs = {
            c.camera_id: runtime.publisher(keys.depth(cell, c.camera_id), f"depth.{c.camera_id}",
                                           express=True, block=block)
            for c in cameras if c.kind == "depth"
        }  # fmt: skip
        self._thermal_pubs = {
            c.camera_id: runtime.publisher(keys.thermal(cell, c.camera_id),
                                           f"thermal.{c.camera_id}", express=True, block=block)
            for c in cameras if c.kind == "thermal"
        }  # fmt: skip
        self._truth_pub = runtime.publisher(keys.truth(cell), "truth")
        # The simulated worker marks the start of each reach, as a real one would press a
        # button while recording training data for the predictor.
        self._reach_start_pub = runtime.publisher(keys.reach_start(cell), "reach_start")
        self._marked_start_s: float | None = None
        self._robot = runtime.latest(keys.robot_state(cell), RobotState, "robot_state")
        self._infos = self._camera_infos(cameras)
        for info in self._infos.values():
            runtime.queryable(keys.camera_info(cell, info.camera), self._answer_info)
            runtime.publisher(keys.camera_info(cell, info.camera), f"info.{info.camera}").put(info)
        if settings.clock == "lockstep":
            self._clock_pub = runtime.publisher(keys.sim_clock(cell), "sim_clock")
            self._tick_ns: int | None = None  # the newest tick sent
            self._override = runtime.latest(keys.override(cell), SpeedOverride, "override")
        runtime.add_status(self._status_details)
        runtime.set_notes(self._notes)

    def _camera_infos(self, cameras: tuple[CameraSpec, ...]) -> dict[str, CameraInfo]:
        depth_ids = [c.camera_id for c in cameras if c.kind == "depth"]
        infos = {}
        for seq, camera in enumerate(cameras, 1):
            mounted = depth_ids[0] if camera.kind == "thermal" and depth_ids else None
            infos[camera.camera_id] = camera_info(
                self._settings.cell, camera, seq, self._start_ns, mounted
            )
        return infos

    def _answer_info(self, query: zenoh.Query) -> None:
        try:
            camera = keys.camera_of(str(query.key_expr))
        except keys.InvalidKeyChunk:
            camera = None  # a wider selector, e.g. hrc/cell/**: answer for every camera
        if camera in self._infos:
            query.reply(keys.camera_info(self._settings.cell, camera), encode(self._infos[camera]))
        else:
            for camera, info in self._infos.items():
                query.reply(keys.camera_info(self._settings.cell, camera), encode(info))

    # -- one frame set ------------------------------------------------------------------------

    def frame_set(self, t_s: float, stamp_ns: int) -> FrameSet:
        """Render and publish the frames and truth of time `t_s` (scenario time)."""
        with self._runtime.processing():
            frames = self._world.step(t_s, self._robot_geometry(stamp_ns))
            self._publish(frames, t_s, stamp_ns)
        self._last_frame_stamp_ns = stamp_ns
        self._step += 1
        return frames

    def _robot_geometry(self, stamp_ns: int) -> RobotGeometry | None:
        """The robot as it stands at the frames' instant: the newest state moved on by its
        joint velocities to it (in realtime the state is some milliseconds older)."""
        state = self._robot.peek()
        if state is not None and state.q.shape != (self._robot_model.n_joints,):
            self._runtime.counters.add("robot_states_ignored")
            self._throttled.warning(
                "q", "ignored a robot state with %d joints (the model has %d)",
                state.q.shape[0], self._robot_model.n_joints,
            )  # fmt: skip
            state = self._good_state
        self._good_state = state
        if state is None:
            return None
        # Motors sit at the joint origins; place the model where the bridge's robot stands.
        model = self._robot_model.mounted_as(state.q, state.tcp_pose)
        q = joints_moved_on(state.q, state.q_dot, (stamp_ns - state.stamp_ns) / 1e9)
        if q is None:
            joints = model.link_transforms(state.q)[1:, :3, 3]
            return RobotGeometry(np.asarray(state.link_spheres), joints)
        centres, radii, _ = model.link_spheres(q)
        return RobotGeometry(np.column_stack([centres, radii]), model.link_transforms(q)[1:, :3, 3])

    def _publish(self, frames: FrameSet, t_s: float, stamp_ns: int) -> None:
        cell = self._settings.cell
        header = {"cell": cell, "stamp_ns": stamp_ns, "source_stamp_ns": stamp_ns}
        for camera, depth in frames.depth_mm.items():
            pub = self._depth_pubs[camera]
            pub.put(DepthFrame(**header, seq=pub.next_seq(), camera=camera, depth_mm=depth))
        for camera, temperature in frames.temperature_c.items():
            pub = self._thermal_pubs[camera]
            pub.put(ThermalFrame(**header, seq=pub.next_seq(), camera=camera,
                                 temperature_c=temperature))  # fmt: skip
        self._truth_pub.put(self._truth_message(frames, t_s, header))
        self._mark_reach_start(frames, t_s, header)

    def _mark_reach_start(self, frames: FrameSet, t_s: float, header: dict) -> None:
        start_s = frames.truth.reach_start_s
        if start_s is None or start_s == self._marked_start_s:
            return
        self._marked_start_s = start_s
        start_ns = _clamp(header["stamp_ns"] + round((start_s - t_s) * 1e9))
        self._reach_start_pub.put(ReachStart(
            **{**header, "source_stamp_ns": start_ns}, seq=self._reach_start_pub.next_seq(),
            region=frames.truth.reaching_region, hand=frames.truth.reaching_hand,
        ))  # fmt: skip

    def _truth_message(self, frames: FrameSet, t_s: float, header: dict) -> SimTruth:
        truth = frames.truth
        to_ns = lambda s: None if s is None else header["stamp_ns"] + round((s - t_s) * 1e9)  # noqa: E731
        return SimTruth(
            **header, seq=self._truth_pub.next_seq(), step=self._step,
            worker_present=truth.worker_present, keypoints=truth.keypoints,
            keypoint_names=KEYPOINT_NAMES if truth.worker_present else (),
            reaching_region=truth.reaching_region, reaching_hand=truth.reaching_hand,
            reach_start_ns=_clamp(to_ns(truth.reach_start_s)),
            reach_end_ns=_clamp(to_ns(truth.reach_end_s)),
            min_distance_m=truth.min_distance_m,
            closest_human_point=truth.closest_human_point,
            closest_robot_point=truth.closest_robot_point,
            motion_source=self._settings.motion if truth.worker_present else "none",
        )  # fmt: skip

    # -- clocks -------------------------------------------------------------------------------

    def run(self) -> None:
        if self._settings.clock == "realtime":
            self._runtime.spin(self._period_ns / 1e9, self._realtime_step)
        else:
            self._run_lockstep()

    def _realtime_step(self) -> None:
        now = time.time_ns()
        self.frame_set((now - self._start_ns) / 1e9, now)
        self._stop_after_max_steps()

    def _stop_after_max_steps(self) -> None:
        if self._settings.max_steps and self._step >= self._settings.max_steps:
            log.info("%d frame sets done: stopping", self._step)
            self._runtime.stop_event.set()

    def _run_lockstep(self) -> None:
        stop = self._runtime.stop_event
        while not stop.is_set():
            sim_ns = (self._step + 1) * self._period_ns
            self._tick(sim_ns)
            if stop.is_set():
                break
            self.frame_set(sim_ns / 1e9, sim_ns)
            self._stop_after_max_steps()

    def _tick(self, sim_ns: int) -> None:
        """Advance the robot to `sim_ns` and wait for its answer (and the override's).

        A tick may be lost (a subscription not routed yet, a stalled peer): while its answer
        is awaited the newest tick is sent again. The bridge and the FIS take a repeated
        tick as a question, not a step: the bridge answers with its state at that time.
        """
        previous = self._robot.peek()
        previous_stamp = -1 if previous is None else previous.stamp_ns
        if self._settings.lockstep_await_override and self._last_frame_stamp_ns >= 0:
            frame_stamp = self._last_frame_stamp_ns
            self._await(
                "override",
                lambda: (
                    (o := self._override.peek()) is not None and o.source_stamp_ns >= frame_stamp
                ),
            )
        self._tick_ns = sim_ns
        self._clock_pub.put(self._clock_tick(sim_ns))
        self._await("robot state", lambda: _stamp(self._robot.peek()) > previous_stamp)

    def _clock_tick(self, sim_ns: int) -> SimClock:
        """The tick to `sim_ns`: the one that comes before frame set `sim_ns / period - 1`."""
        override = self._override.peek()
        return SimClock(
            cell=self._settings.cell, seq=self._clock_pub.next_seq(), stamp_ns=sim_ns,
            source_stamp_ns=sim_ns, step=sim_ns // self._period_ns - 1, sim_time_ns=sim_ns,
            override_stamp_ns=None if override is None else override.stamp_ns,
        )  # fmt: skip

    def _await(self, what: str, condition) -> None:
        started = time.monotonic()
        deadline = started + self._settings.lockstep_timeout_s
        resend_at = started + LOCKSTEP_RESEND_S
        while not condition():
            if self._runtime.stop_event.is_set():
                return
            now = time.monotonic()
            if now > deadline:
                self._runtime.counters.add("lockstep_timeouts")
                log.warning("lockstep: no %s after %.1f s, going on", what,
                            self._settings.lockstep_timeout_s)  # fmt: skip
                return
            if now > resend_at and self._tick_ns is not None:
                self._runtime.counters.add("lockstep_resent_ticks")
                self._clock_pub.put(self._clock_tick(self._tick_ns))
                resend_at = now + LOCKSTEP_RESEND_S
            self._runtime.stop_event.wait(0.0005)

    # -- status -------------------------------------------------------------------------------

    def _status_details(self) -> dict[str, float | int | str | None]:
        return {"step": self._step, "clock": self._settings.clock, "motion": self._settings.motion}

    def _notes(self) -> tuple[str, ...]:
        if self._robot.peek() is None:
            return ("no robot state received yet: the robot is not rendered",)
        return ()


def _stamp(state: RobotState | None) -> int:
    return -1 if state is None else state.stamp_ns


def _clamp(stamp: int | None) -> int | None:
    return None if stamp is None else max(0, stamp)
