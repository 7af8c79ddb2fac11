"""The robot bridge node: speed overrides in, robot state out.

Consumes `hrc/{cell}/safety/override` (and `hrc/{cell}/sim/clock` in lockstep); produces
`hrc/{cell}/robot/state` at the control rate. Each control period it passes the overrides
that arrived through the gate (stale, out-of-order and malformed ones are rejected and
counted), feeds the watchdog with the accepted ones, lets the governor turn
min(k_override, k_watchdog) into the applied k, writes it to the controller's speed-override
register, steps the controller and publishes the state with the link spheres. An override
holds only while its measurement is younger than its T_R plus one control period. In
lockstep an override stamped ahead of the control period (by at most a watchdog timeout)
waits for that period instead of being rejected.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from common import keys
from common.geometry import make_transform, rotation_from_rpy
from common.messages import RobotState, SimClock, SpeedOverride
from common.robot_model import RobotModel, sia5d
from common.runtime import ServiceRuntime, ThrottledLog
from services.robot_bridge.arbiter import MAX_SOURCES, OverrideArbiter
from services.robot_bridge.controller import ControllerAdapter, SimulatedController
from services.robot_bridge.settings import RobotBridgeSettings
from services.robot_bridge.speed_governor import SpeedGovernor
from services.robot_bridge.trajectory import default_sia5d_task

log = logging.getLogger(__name__)
SERVICE = "robot_bridge"
MAX_STEPS_PER_TICK = 1250  # 10 s of control periods at 125 Hz: more is not a real tick
JOIN_AFTER_STEPS = 125  # lockstep: a first tick over 1 s ahead is a run already going


def robot_model(settings: RobotBridgeSettings) -> RobotModel:
    rotation = rotation_from_rpy(0.0, 0.0, settings.base_yaw)
    base = make_transform(rotation, np.array([settings.base_x, settings.base_y, settings.base_z]))
    return sia5d(base_transform=base)


class RobotBridge:
    """Wires the governor and a controller adapter to the bus."""

    def __init__(
        self,
        runtime: ServiceRuntime,
        settings: RobotBridgeSettings,
        controller: ControllerAdapter | None = None,
        model: RobotModel | None = None,
    ) -> None:
        self._runtime = runtime
        self._settings = settings
        self._model = model or robot_model(settings)
        self._controller = controller or SimulatedController(
            self._model, default_sia5d_task(self._model)
        )
        self._dt = 1.0 / settings.rate_hz
        self._arbiter = OverrideArbiter(
            settings.watchdog_timeout_s, int(settings.override_max_age_s * 1e9)
        )
        self._governor = SpeedGovernor(settings.stop_time_s, settings.rise_rate_per_s)
        self._k_override = 0.0
        # Per source, its last accepted override (the arbiter keeps rejected ones that limit).
        self._source_overrides: dict[str, SpeedOverride] = {}
        self._heard = False
        self._rejected = 0
        self._pending: list[SpeedOverride] = []
        self._newest_override_stamp = -1
        self._throttled = ThrottledLog(log)
        self._latencies_ms: list[float] = []  # capture to first application, per capture
        self._last_applied_source_ns = -1
        self._now_ns = 0 if settings.clock == "lockstep" else time.time_ns()
        self._was_moving = False
        self._stepped = False  # lockstep: no control period run yet

        cell = settings.cell
        self._overrides = runtime.queue(keys.override(cell), SpeedOverride, "override")
        self._state_pub = runtime.publisher(keys.robot_state(cell), "robot_state", express=True)
        self._clock = (
            runtime.latest(keys.sim_clock(cell), SimClock, "sim_clock")
            if settings.clock == "lockstep"
            else None
        )
        self._now_s = self._now_ns / 1e9 if settings.clock == "lockstep" else time.monotonic()
        self._last_state = self._state(self._now_ns, self._now_s, 0.0, 0.0)
        runtime.add_status(self._status_details)
        runtime.set_notes(self._notes)
        if settings.user is None and (settings.mode == "peer" or settings.listen):
            log.warning(
                "robot bridge without authentication in %s mode%s: any process that reaches "
                "it may publish overrides; for development only (deploy behind the router "
                "with --user and --password-file)", settings.mode,
                f", listening on {settings.listen}" if settings.listen else "",
            )  # fmt: skip

    # -- the control step ---------------------------------------------------------------------

    def control_step(
        self, now_ns: int, publish: bool = True, now_s: float | None = None
    ) -> RobotState:
        """One control period ending at `now_ns` (stamp clock; `now_s` monotonic, default
        the same instant): gate and watchdogs, governor, controller register."""
        now_s = now_ns / 1e9 if now_s is None else now_s
        try:
            with self._runtime.processing():
                self._now_ns, self._now_s = now_ns, now_s
                self._take_overrides(now_ns, now_s)
                k_watchdog = self._arbiter.k_watchdog(now_s)
                self._k_override = self._arbiter.k_override(now_s)
                applied = self._governor.step(self._k_override, k_watchdog, self._dt)
                self._controller.write_speed_override(applied)
                self._controller.step(self._dt)
                state = self._state(now_ns, now_s, k_watchdog, applied)
        except Exception:
            # Whatever failed, the register must not keep a speed the bridge no longer backs,
            # and the governor must rise again from that 0, not jump back to its old speed.
            self._governor.reset()
            self._controller.write_speed_override(0.0)
            raise
        self._last_state = state
        if publish:
            self._state_pub.put(state)
        if self._arbiter.measurement_expired(now_s):
            self._runtime.counters.add("measurement_expired_periods")
        self._record_latency(state)
        self._log_transitions(applied)
        return state

    def _await_override(self, stamp_ns: int, timeout_s: float = 1.0) -> None:
        """Lockstep: hold the tick until the override the simulator saw has arrived here."""
        deadline = time.monotonic() + timeout_s
        while self._newest_override_stamp < stamp_ns and time.monotonic() < deadline:
            override = self._overrides.get(timeout=0.01)
            if override is not None:
                self._pending.append(override)
                self._newest_override_stamp = max(self._newest_override_stamp, override.stamp_ns)

    def _take_overrides(self, now_ns: int, now_s: float) -> None:
        arrived = self._overrides.drain()
        for override in arrived:
            self._newest_override_stamp = max(self._newest_override_stamp, override.stamp_ns)
        pending, self._pending = [*self._pending, *arrived], []
        if self._clock is not None:
            # Lockstep: an override made later in this tick waits for its period; one dated
            # further ahead than a watchdog timeout goes to the gate (rejected as future).
            horizon_ns = now_ns + round(self._settings.watchdog_timeout_s * 1e9)
            waiting = [now_ns < o.stamp_ns <= horizon_ns for o in pending]
            self._pending = [o for o, wait in zip(pending, waiting, strict=True) if wait]
            pending = [o for o, wait in zip(pending, waiting, strict=True) if not wait]
        for override in pending:
            verdict = self._arbiter.offer(
                override.source, override.seq, override.stamp_ns, override.k,
                override.source_stamp_ns, now_ns, now_s,
                measurement_valid_s=override.t_r + self._dt, override=override,
            )  # fmt: skip
            self._heard = True
            if not verdict.accepted:
                self._rejected += 1
                self._runtime.counters.add("overrides_rejected")
                held = ""
                if verdict.held:
                    self._runtime.counters.add("overrides_held")
                    held = f" (k held at most {override.k:.2f} for a watchdog timeout)"
                self._throttled.warning(
                    "rejected", "rejected override %d of %s: %s%s", override.seq,
                    override.source, verdict.reason, held,
                )  # fmt: skip
                continue
            self._source_overrides[override.source] = override

    def _record_latency(self, state: RobotState) -> None:
        """Capture to applied, once per capture: repeats of a decision on the same
        measurement (heartbeats), fail-safe stops (stamped when made) and rejected overrides
        holding k are not latency."""
        source_ns = state.override_source_stamp_ns
        if source_ns is None or source_ns == self._last_applied_source_ns:
            return
        self._last_applied_source_ns = source_ns
        in_force, rejected_as = self._override_in_force(self._now_s)
        if in_force is not None and in_force.mode != "fail_safe" and rejected_as is None:
            self._latencies_ms.append((state.stamp_ns - source_ns) / 1e6)
            del self._latencies_ms[:-2048]

    def _state(self, now_ns: int, now_s: float, k_watchdog: float, applied: float) -> RobotState:
        q, q_dot = self._controller.read_joint_state()
        centres, radii, link_index = self._model.link_spheres(q)
        return RobotState(
            cell=self._settings.cell,
            seq=self._state_pub.next_seq(),
            stamp_ns=now_ns,
            source_stamp_ns=now_ns,
            q=q,
            q_dot=q_dot,
            tcp_pose=self._controller.tcp,
            link_spheres=np.column_stack([centres, radii]),
            sphere_link=link_index.astype(np.int16),
            link_names=self._model.link_names,
            applied_k=applied,
            k_override=self._k_override,
            k_watchdog=k_watchdog,
            mode=self._governor.mode.value,
            override_age_s=self._arbiter.age_s(now_s),
            override_source_stamp_ns=self._arbiter.source_stamp_ns(now_s),
            overrides_rejected=self._rejected,
            task_time_s=float(getattr(self._controller, "tau", 0.0)),
            cycle=self._controller.cycle_count,
            clock=self._settings.clock,
            stop_time_s=self._settings.stop_time_s,
            rise_rate_per_s=self._settings.rise_rate_per_s,
            control_period_s=1.0 / self._settings.rate_hz,
            watchdog_timeout_s=self._settings.watchdog_timeout_s,
        )

    def _log_transitions(self, applied: float) -> None:
        moving = applied > 0.0
        if moving != self._was_moving:
            if moving:
                log.info("robot moving (k = %.3g)", applied)
            else:
                log.info("robot stopped: %s", self._stop_cause())
        self._was_moving = moving

    def _override_in_force(self, now_s: float) -> tuple[SpeedOverride | None, str | None]:
        """The override in force, and why it was rejected when a rejected one limits k."""
        in_force = self._arbiter.in_force(now_s)
        if in_force is None:
            return None, None
        if in_force.rejection is not None:
            return in_force.rejection.override, in_force.rejection.reason
        return self._source_overrides.get(in_force.source), None

    def _stop_cause(self) -> str:
        if not self._heard:
            return "no override received yet (is the safety FIS running?)"
        now_s = self._now_s  # once: the control thread moves it on
        if self._arbiter.crowded(now_s):
            return f"more than {MAX_SOURCES} safety sources heard at once (a fault)"
        in_force, rejected_as = self._override_in_force(now_s)
        if in_force is None:
            return f"watchdog: no valid override for {self._settings.watchdog_timeout_s} s"
        if self._arbiter.measurement_expired(now_s):
            return "the override in force rests on a measurement older than its T_R"
        reason = in_force.reason or "no reason"
        if rejected_as is not None:
            reason = f"{reason}; rejected as {rejected_as}, so held for one watchdog timeout"
        return f"override k = {in_force.k:.2f} from {in_force.source} ({reason})"

    # -- status -------------------------------------------------------------------------------

    def _status_details(self) -> dict[str, float | int | str | None]:
        latencies = np.array(self._latencies_ms[-1024:])
        return {
            "applied_k": self._governor.applied,
            "mode": self._governor.mode.value,
            "cycle": self._controller.cycle_count,
            "capture_to_apply_ms_p50": float(np.percentile(latencies, 50))
            if latencies.size
            else None,
            "capture_to_apply_ms_p99": float(np.percentile(latencies, 99))
            if latencies.size
            else None,
        }

    def _notes(self) -> tuple[str, ...]:
        if self._governor.applied == 0.0:
            return (f"held still: {self._stop_cause()}",)
        return ()

    # -- lifecycle ----------------------------------------------------------------------------

    def run(self) -> None:
        """Run until the runtime's stop event: own timer, or the simulator's clock.

        However it ends, the speed-override register is left at 0.
        """
        try:
            if self._clock is None:
                self._runtime.spin(
                    self._dt, lambda: self.control_step(time.time_ns(), now_s=time.monotonic())
                )
            else:
                self._run_lockstep()
        finally:
            self._controller.write_speed_override(0.0)

    def _run_lockstep(self) -> None:
        dt_ns = round(self._dt * 1e9)
        stop = self._runtime.stop_event
        while not stop.is_set():
            if not self._clock.arrived.wait(0.1):
                continue
            tick = self._clock.take()
            if tick is None:
                continue
            steps = (tick.sim_time_ns - self._now_ns) // dt_ns
            if steps > JOIN_AFTER_STEPS and not self._stepped:
                # A bridge (re)started into a running simulation joins it where it is.
                log.info("lockstep: joining the simulation at t = %.3f s", tick.sim_time_ns / 1e9)
                self._now_ns = tick.sim_time_ns - dt_ns
                steps = 1
            if steps > MAX_STEPS_PER_TICK:
                self._runtime.counters.add("ticks_rejected")
                self._throttled.warning(
                    "tick", "ignored a sim/clock tick %.1f s ahead (at most %.1f s per tick)",
                    (tick.sim_time_ns - self._now_ns) / 1e9, MAX_STEPS_PER_TICK * self._dt,
                )  # fmt: skip
                continue
            if tick.override_stamp_ns is not None:
                self._await_override(tick.override_stamp_ns)
            # One answer per tick: the state at the tick, after every control period to it.
            for i in range(max(0, steps)):
                if stop.is_set():
                    return
                self._lockstep_step(self._now_ns + dt_ns, publish=i == steps - 1)
            if steps <= 0:
                self._state_pub.put(self._last_state)

    def _lockstep_step(self, now_ns: int, publish: bool) -> None:
        """One control period of a tick; an error is logged and counted (the register is
        already at 0), as in realtime, and the clock goes on."""
        self._stepped = True
        try:
            self.control_step(now_ns, publish=publish)
        except Exception:
            self._now_ns = now_ns
            self._runtime.counters.add("step_errors")
            self._throttled.warning("step", "error in a lockstep control period", exc_info=True)
            if publish:  # the simulator awaits a state of this tick: the last one, restamped
                stopped = {"seq": self._state_pub.next_seq(), "stamp_ns": now_ns,
                           "source_stamp_ns": now_ns, "applied_k": 0.0}  # fmt: skip
                self._last_state = self._last_state.model_copy(update=stopped)
                self._state_pub.put(self._last_state)
