"""The safety FIS node: the closest human-robot pair and the robot state in, the override out.

Consumes `perception/closest`, `robot/state`, `prediction/region` when a predictor runs, and
`sim/clock` in lockstep (newest values); produces `safety/override` on every closest-point
message and, in realtime, at least every heartbeat (in lockstep, on every clock tick too).
Of several measurements of one capture (replicas of sensor fusion), the least k is sent;
the monitor starts holding, for this may be a restart into a running cell.
The decision itself is `SafetyMonitor` (pure); this module only wires it to the bus, keeps
the measured reaction times (from the override in force in the robot states: how old its
measurement was when the next took over) and reports them in the status.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import replace

import numpy as np

from common import keys
from common.messages import (
    ClosestPoints,
    RegionPrediction,
    RobotState,
    SimClock,
    SpeedOverride,
)
from common.robot_model import sia5d
from common.runtime import ServiceRuntime, ThrottledLog
from services.safety_fis.monitor import (
    ClosestMeasurement,
    Decision,
    MonitorConfig,
    ReachPrediction,
    RobotStatus,
    SafetyMonitor,
    fail_safe,
    horizon_s,
    path_spheres,
    velocity_sigma,
)
from services.safety_fis.separation import SeparationParameters
from services.safety_fis.settings import SafetyFisSettings

log = logging.getLogger(__name__)
MAX_SAME_CAPTURE = 8  # measurements of one capture decided on: more replicas than that is a fault
SERVICE = "safety_fis"


def monitor_config(settings: SafetyFisSettings) -> MonitorConfig:
    separation = SeparationParameters(
        t_r=settings.t_r, t_s=settings.t_s, b=settings.b, c=settings.c, z_s=settings.z_s,
        z_r=settings.z_r, nu=settings.nu,
    )  # fmt: skip
    return MonitorConfig(
        mode=settings.fis_mode, separation=separation,
        closest_timeout_s=settings.closest_timeout_s,
        robot_state_timeout_s=settings.robot_state_timeout_s,
        measured_latency=settings.measured_latency,
        lost_person_hold_s=settings.lost_person_hold_s,
        max_clock_skew_s=settings.max_clock_skew_s,
        max_velocity_sigma=settings.max_velocity_sigma,
        robot_max_speed_m_s=settings.robot_max_speed_m_s,
        robot_max_acceleration_m_s2=settings.robot_max_acceleration_m_s2,
    )  # fmt: skip


def measurement(message: ClosestPoints) -> ClosestMeasurement:
    stamp = message.robot_state_stamp_ns
    return ClosestMeasurement(
        capture_s=message.source_stamp_ns / 1e9, present=message.present,
        distance_m=message.distance_m, human_point=np.asarray(message.tracked_point),
        human_velocity=np.asarray(message.tracked_velocity),
        robot_point=np.asarray(message.robot_point),
        robot_velocity=np.asarray(message.robot_point_velocity),
        temperature_c=message.human_temperature_c,
        human_velocity_sigma=velocity_sigma(message.tracked_covariance),
        robot_k=message.robot_applied_k,
        robot_state_s=None if stamp is None else stamp / 1e9,
        sphere_gaps=np.asarray(message.sphere_gaps_m),
        sphere_approach=np.asarray(message.sphere_approach_m_s),
    )  # fmt: skip


class SafetyFis:
    def __init__(self, runtime: ServiceRuntime, settings: SafetyFisSettings) -> None:
        self._runtime = runtime
        self._settings = settings
        self._throttled = ThrottledLog(log)
        self._monitor = SafetyMonitor(monitor_config(settings))
        self._monitor.hold_at_start()  # this may be a restart: see hold_at_start
        # A decision on every closest point; in lockstep also on every tick of the simulator's
        # clock, so that while perception is silent (its background capture, a crash) the
        # simulator still hears a fail-safe override for every frame.
        self._wake = threading.Event()
        # By capture: a late measurement (a slower replica's) never replaces a newer one
        # that is still fresh.
        newest_for = settings.closest_timeout_s
        self._closest = runtime.latest(keys.closest(settings.cell), ClosestPoints, "closest",
                                       on_message=self._note_closest,
                                       by_capture_s=newest_for)  # fmt: skip
        # Every measurement of the newest capture: replicas of sensor fusion may disagree.
        self._capture_group: list[ClosestPoints] = []
        self._group_overflowed = False  # more measurements of its capture than it holds
        self._group_lock = threading.Lock()
        self._robot = runtime.latest(keys.robot_state(settings.cell), RobotState, "robot_state",
                                     on_message=self._note_applied)  # fmt: skip
        self._clock = None
        if settings.clock == "lockstep":
            self._clock = runtime.latest(keys.sim_clock(settings.cell), SimClock, "sim_clock",
                                         on_message=lambda _: self._wake.set())  # fmt: skip
        self._prediction = runtime.latest(keys.region_prediction(settings.cell), RegionPrediction,
                                          "region_prediction",
                                          by_capture_s=newest_for)  # fmt: skip
        self._model = sia5d()
        # In lockstep the simulator awaits every frame set's override: it waits, not drops.
        self._override_pub = runtime.publisher(keys.override(settings.cell), "override",
                                               express=True,
                                               block=settings.clock == "lockstep")  # fmt: skip
        self._last: Decision | None = None
        # Reaction times: how old a measurement the FIS decided on was when the bridge's
        # states stopped showing it in force (a fail-safe stop, stamped when made, is not
        # one). Noted in the robot state's callback, so no realtime state is missed (lockstep
        # sends one per tick); handed to the monitor by the work loop.
        self._decided: set[int] = set()  # capture stamps decided on (set: safe to read there)
        self._decided_order: deque[int] = deque()
        self._in_force_source_ns = -1
        self._reaction_times: deque[float] = deque(maxlen=1024)
        runtime.add_status(self._status_details)
        runtime.set_notes(self._notes)

    # -- the work loop ------------------------------------------------------------------------

    def run(self) -> None:
        stop = self._runtime.stop_event
        lockstep = self._settings.clock == "lockstep"
        wait_s = 0.1 if lockstep else self._settings.heartbeat_s
        while not stop.is_set():
            woken = self._wake.wait(wait_s)
            if lockstep and not woken:
                continue
            self._wake.clear()
            try:
                self.decide_and_publish()
            except Exception as error:
                self._publish_decision_error(error)

    def _publish_decision_error(self, error: Exception) -> None:
        """Whatever failed, the bridge must hear a stop with its reason, not silence (its
        watchdog would also stop the robot, but without saying why)."""
        self._runtime.counters.add("decision_errors")
        self._throttled.warning("error", "decision failed: k = 0", exc_info=True)
        stop_now = Decision(0.0, "fail_safe", f"decision error: {error}", None, None, None)
        self._last = stop_now
        try:
            now_ns = self._now_ns(self._closest.peek(), self._robot.peek())
            self._override_pub.put(self._message(stop_now, now_ns, now_ns))
        except Exception:  # the bus itself failing: the bridge's watchdog stops the robot
            self._runtime.counters.add("publish_errors")
            self._throttled.warning("publish", "could not publish the stop", exc_info=True)

    def decide_and_publish(self) -> Decision:
        closest, robot = self._closest.peek(), self._robot.peek()
        while self._reaction_times:
            self._monitor.record_reaction_time(self._reaction_times.popleft())
        now_ns = self._now_ns(closest, robot)
        prediction = self._prediction.peek()
        status = None if robot is None else self._robot_status(robot, prediction is not None)
        reach = None if prediction is None else reach_prediction(prediction)
        steps_back = self._monitor.clock_steps_back
        if closest is None:
            decision = self._monitor.decide(None, status, now_ns / 1e9, reach)
        elif (group := self._capture_of(closest)) is None:
            # Those it could not hold may be the replica that sees the person nearest.
            decision = fail_safe(
                f"more than {MAX_SAME_CAPTURE} measurements of one capture (too many sensor "
                "fusion replicas, or a link duplicating)"
            )
        else:
            measurements = [measurement(m) for m in group]
            decision, _ = self._monitor.decide_least(measurements, status, now_ns / 1e9, reach)
        # A fail-safe stop rests on the absence of fresh data: it is as new as "now".
        fresh = closest is not None and decision.mode != "fail_safe"
        source_ns = closest.source_stamp_ns if fresh else now_ns
        if fresh and source_ns not in self._decided:
            self._decided.add(source_ns)
            self._decided_order.append(source_ns)
            if len(self._decided_order) > 256:
                self._decided.discard(self._decided_order.popleft())
        self._override_pub.put(self._message(decision, now_ns, source_ns))
        self._count(decision)
        if self._monitor.clock_steps_back > steps_back:
            self._runtime.counters.add("clock_steps_back")
            self._throttled.warning("clock", "a fresh capture older than one decided on: the "
                                    "clock stepped back, so the lost-person hold runs again "
                                    "from it")  # fmt: skip
        self._last = decision
        return decision

    def _note_closest(self, message: ClosestPoints) -> None:
        """In zenoh's thread: group the measurements of the newest capture, wake the loop."""
        with self._group_lock:
            group = self._capture_group
            if group and group[0].source_stamp_ns == message.source_stamp_ns:
                if len(group) < MAX_SAME_CAPTURE:
                    group.append(message)
                elif not self._group_overflowed:
                    self._group_overflowed = True
                    self._runtime.counters.add("same_capture.overflow")
                self._runtime.counters.add("same_capture.closest")
            else:
                self._capture_group = [message]
                self._group_overflowed = False
        self._wake.set()

    def _capture_of(self, closest: ClosestPoints) -> list[ClosestPoints] | None:
        """Every measurement of the capture of `closest` that arrived (one per replica);
        None when more arrived than a group holds."""
        with self._group_lock:
            group, overflowed = list(self._capture_group), self._group_overflowed
        if not group or group[0].source_stamp_ns != closest.source_stamp_ns:
            return [closest]
        if overflowed:
            return None
        return group if any(m is closest for m in group) else [*group, closest]

    def _now_ns(self, closest: ClosestPoints | None, robot: RobotState | None) -> int:
        """Wall time in realtime; in lockstep the simulator's clock: its newest tick, or a
        newer capture or robot state."""
        if self._clock is None:
            return time.time_ns()
        tick = self._clock.peek()
        stamps = [closest.source_stamp_ns] if closest is not None else []
        stamps += [robot.stamp_ns] if robot is not None else []
        stamps += [tick.sim_time_ns] if tick is not None else []
        return max(stamps, default=0)

    def _robot_status(self, robot: RobotState, with_path: bool) -> RobotStatus:
        """The state; `with_path`: also the link spheres now and at a third, two thirds and
        the end of the reaction-and-stopping horizon on the current joint velocities (the
        path segment a predicted reach must keep clear of). Only a prediction needs that
        forward kinematics."""
        status = RobotStatus(robot.stamp_ns / 1e9, robot.stop_time_s,
                             rise_rate_per_s=robot.rise_rate_per_s,
                             control_period_s=robot.control_period_s)  # fmt: skip
        if not with_path:
            return status
        horizon = horizon_s(self._monitor.config.separation, status,
                            self._monitor.reaction_time_s())  # fmt: skip
        spheres = np.asarray(robot.link_spheres, dtype=float)
        mounted = self._model.mounted_as(robot.q, robot.tcp_pose)
        if not mounted.describes(robot.q, spheres[:, :3]):
            # Another tool frame, a gripper's spheres: the model cannot say where they go.
            # Each sphere grows by the farthest any robot point travels over the horizon.
            travel = self._monitor.config.robot_max_speed_m_s * horizon
            return replace(status, spheres_ahead=spheres + np.array([0.0, 0.0, 0.0, travel]))
        path = path_spheres(mounted, spheres, robot.q, robot.q_dot, horizon)
        path[:, 3] = np.tile(spheres[:, 3], len(path) // len(spheres))  # the state's radii
        return replace(status, spheres_ahead=path)

    def _note_applied(self, robot: RobotState) -> None:
        """In zenoh's thread: when the measurement in force changes, note how old the one it
        replaces had grown (no blocking)."""
        source_ns = robot.override_source_stamp_ns
        if source_ns is None or source_ns == self._in_force_source_ns:
            return
        replaced, self._in_force_source_ns = self._in_force_source_ns, source_ns
        if replaced in self._decided:
            self._reaction_times.append((robot.stamp_ns - replaced) / 1e9)

    def _count(self, decision: Decision) -> None:
        counters = self._runtime.counters
        counters.add(f"decisions.{decision.mode}")
        if decision.mode == "fail_safe":
            self._throttled.warning("fail_safe", "k = 0: %s", decision.reason)
        elif decision.k <= 0.0:
            counters.add("stops")

    # -- messages -----------------------------------------------------------------------------

    def _message(self, decision: Decision, now_ns: int, source_ns: int) -> SpeedOverride:
        p = self._monitor.config.separation
        t = decision.terms
        s = t.s if t is not None else 0.0
        return SpeedOverride(
            cell=self._settings.cell, seq=self._override_pub.next_seq(), stamp_ns=now_ns,
            source_stamp_ns=source_ns, k=decision.k, separation_m=s,
            warning_m=t.warning if t is not None else 0.0, distance_m=decision.distance_m,
            alpha=t.alpha if t is not None else 1.0, v_h=t.v_h if t is not None else 0.0,
            v_r=t.v_r if t is not None else 0.0,
            t_r=t.t_r if t is not None else self._monitor.reaction_time_s(),
            t_s=t.t_s if t is not None else p.t_s, b=t.b if t is not None else p.b,
            c=p.c, z_s=p.z_s, z_r=p.z_r, mode=decision.mode, reason=decision.reason,
            source=self._settings.instance,
        )  # fmt: skip

    # -- status -------------------------------------------------------------------------------

    def _status_details(self) -> dict[str, float | int | str | None]:
        last = self._last
        return {
            "k": None if last is None else last.k,
            "mode": None if last is None else last.mode,
            "reason": None if last is None else last.reason,
            "input_age_s": None if last is None else last.input_age_s,
            "t_r_s": self._monitor.reaction_time_s(),
            "reaction_time_p99_s": self._monitor.reaction_p99_s,
            "reaction_time_samples": self._monitor.reaction_samples,
            "fis_mode": self._settings.fis_mode,
            "clock_steps_back": self._monitor.clock_steps_back,
        }

    def _notes(self) -> tuple[str, ...]:
        if self._closest.peek() is None:
            return ("no closest-point message yet: the robot is held at k = 0",)
        return ()


def reach_prediction(message: RegionPrediction) -> ReachPrediction:
    volume = None
    if message.region_lower_m is not None and message.region_upper_m is not None:
        volume = (np.array(message.region_lower_m), np.array(message.region_upper_m))
    return ReachPrediction(message.source_stamp_ns / 1e9, message.region_closest_to_robot, volume)
