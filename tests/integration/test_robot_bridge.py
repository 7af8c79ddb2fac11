"""The robot bridge on an isolated in-process session, driven by overrides the test publishes."""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import pytest

from common import keys
from common.codec import encode
from common.messages import RobotState, SpeedOverride
from common.runtime import ServiceRuntime
from services.robot_bridge.service import RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings
from tests.conftest import wait_for

CELL = "it1"


def override(
    seq: int, k: float, stamp_ns: int | None = None, capture_ns: int | None = None,
    t_r: float = 0.1, source: str = "safety_fis", mode: str = "constant", reason: str = "",
) -> SpeedOverride:  # fmt: skip
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    capture = stamp if capture_ns is None else capture_ns
    return SpeedOverride(
        cell=CELL, seq=seq, stamp_ns=stamp, source_stamp_ns=capture, k=k, separation_m=1.0,
        warning_m=2.0, distance_m=3.0, alpha=1.0, v_h=1.6, v_r=0.5, t_r=t_r, t_s=0.3, b=0.07,
        c=0.2, z_s=0.1, z_r=0.02, mode=mode, source=source, reason=reason,
    )  # fmt: skip


@contextlib.contextmanager
def running_bridge(session, **settings):
    config = RobotBridgeSettings(cell=CELL, instance="t0", mode="peer", **settings)
    runtime = ServiceRuntime("robot_bridge", config, session=session)
    node = RobotBridge(runtime, config)
    states: list[RobotState] = []
    runtime.latest(keys.robot_state(CELL), RobotState, "probe", on_message=states.append)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        yield session, states, runtime
    finally:
        runtime.close()
        thread.join(5)


@pytest.fixture
def bridge(isolated_session):
    with running_bridge(isolated_session) as running:
        yield running


class OverrideSource:
    """Publishes overrides at 50 Hz from a thread until stopped, like a safety FIS would."""

    def __init__(
        self, session, k: float, capture_ns: int | None = None, t_r: float = 0.1,
        clock_offset_ns: int = 0, **fields,
    ) -> None:  # fmt: skip
        self._publisher = session.declare_publisher(keys.override(CELL))
        self.k = k
        self.capture_ns = capture_ns  # None: each override on a new measurement
        self.t_r = t_r
        self.clock_offset_ns = clock_offset_ns  # added to its stamps: a clock that is off
        self.fields = fields  # source, mode, reason
        self.seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            self.seq += 1
            stamp = time.time_ns() + self.clock_offset_ns
            message = override(self.seq, self.k, stamp_ns=stamp, capture_ns=self.capture_ns,
                               t_r=self.t_r, **self.fields)  # fmt: skip
            self._publisher.put(encode(message))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def test_held_still_without_overrides(bridge):
    _, states, runtime = bridge
    wait_for(lambda: len(states) > 30, what="robot states")
    assert all(s.applied_k == 0.0 and s.mode == "stopped" for s in states)
    assert np.allclose(states[0].q, states[-1].q)
    assert any("held still" in note for note in runtime.status().notes)


def test_moves_with_overrides_and_stops_when_they_stop(bridge):
    session, states, _ = bridge
    source = OverrideSource(session, k=1.0)
    wait_for(lambda: states and states[-1].applied_k == 1.0, what="full speed")
    moving = states[-1]
    assert moving.mode == "full" and np.abs(moving.q_dot).max() > 0
    source.stop()
    wait_for(lambda: states[-1].applied_k == 0.0, timeout_s=2.0, what="stop")
    seen = list(states)
    index = 1 + max(i for i, s in enumerate(seen) if s.k_watchdog == 1.0)
    tripped = seen[index]
    # The watchdog trips at the first control step after the last override aged 0.1 s...
    step_s = (tripped.stamp_ns - seen[index - 1].stamp_ns) / 1e9
    assert tripped.override_age_s <= 0.1 + step_s + 0.001, (tripped.override_age_s, step_s)
    # ...and braking from full speed takes T_S (0.3 s) of the bridge's 8 ms control periods,
    # counted by the states' seq: on a loaded machine periods run late, never fewer.
    stopped = next(s for s in seen[index:] if s.applied_k == 0.0)
    assert stopped.seq - tripped.seq <= round(0.3 / 0.008) + 2, (tripped, stopped)
    assert np.abs(states[-1].q_dot).max() == 0.0


def test_rejects_stale_and_out_of_order_overrides(isolated_session):
    # The fresh override must stay in force while the test looks: a watchdog and T_R of
    # about a second, and an age limit (0.4 s) under the stale one's 0.5 s.
    with running_bridge(isolated_session, watchdog_timeout_s=1.0, override_max_age_s=0.4) as (
        session, states, _
    ):  # fmt: skip
        publisher = session.declare_publisher(keys.override(CELL))
        publisher.put(encode(override(1, 1.0, stamp_ns=time.time_ns() - 500_000_000)))
        wait_for(lambda: states and states[-1].overrides_rejected >= 1, what="stale rejected")
        fresh = override(10, 0.5, t_r=0.9)
        publisher.put(encode(fresh))
        wait_for(lambda: states[-1].k_override == 0.5, what="fresh accepted")
        publisher.put(encode(override(9, 1.0, stamp_ns=fresh.stamp_ns - 1_000_000, t_r=0.9)))
        wait_for(lambda: states[-1].overrides_rejected >= 2, what="out of order rejected")
        assert states[-1].k_override == 0.5


def test_overrides_on_a_measurement_older_than_t_r_stop_the_robot(bridge):
    session, states, runtime = bridge
    # A FIS that keeps re-deciding on one measurement: fresh overrides, one old capture.
    source = OverrideSource(session, k=1.0, capture_ns=time.time_ns(), t_r=0.5)
    try:
        wait_for(lambda: states and states[-1].k_override == 1.0, what="moving on it")
        # T_R (0.5 s) plus one control period after the capture, the override no longer holds.
        wait_for(lambda: states[-1].applied_k == 0.0 and states[-1].k_override == 0.0,
                 timeout_s=2.0, what="stopped on the expired measurement")  # fmt: skip
        assert states[-1].k_watchdog == 1.0, "the source is alive; its measurement is too old"
        status = runtime.status()
        assert status.counters.get("measurement_expired_periods", 0) > 0
        assert any("older than its T_R" in note for note in status.notes)
    finally:
        source.stop()


def test_with_two_sources_the_one_in_force_explains_the_stop_and_counts_no_latency(
    isolated_session,
):
    # A watchdog and a T_R long enough that fis-a never lapses while the test looks.
    with running_bridge(isolated_session, watchdog_timeout_s=1.0) as (session, states, runtime):
        # fis-a stops the robot fail-safe; fis-b, publishing as often, would let it go.
        stopping = OverrideSource(session, k=0.0, t_r=0.9, source="fis-a", mode="fail_safe",
                                  reason="robot state 0.2 s old")  # fmt: skip
        going = None
        try:
            wait_for(lambda: any("from fis-a" in n for n in runtime.status().notes),
                     what="fis-a in force")  # fmt: skip
            going = OverrideSource(session, k=1.0, t_r=0.9, source="fis-b", mode="fis",
                                   reason="clear")  # fmt: skip
            wait_for(lambda: going.seq > 20, what="fis-b publishing")
            status = runtime.status()
            assert any("from fis-a (robot state 0.2 s old)" in note for note in status.notes)
            # A fail-safe stop is stamped when made: it is no capture-to-apply latency,
            # whichever source the bridge heard last.
            assert status.details["capture_to_apply_ms_p50"] is None
            assert states[-1].applied_k == 0.0
        finally:
            stopping.stop()
            if going is not None:
                going.stop()


def test_a_rejected_override_that_lowered_k_explains_the_stop(isolated_session):
    # A watchdog, T_R and age limit long enough that none is the cause while the test looks.
    with running_bridge(isolated_session, watchdog_timeout_s=1.0, override_max_age_s=1.0) as (
        session, states, runtime
    ):  # fmt: skip
        publisher = session.declare_publisher(keys.override(CELL))
        going = override(10, 1.0, t_r=0.9, reason="clear")
        publisher.put(encode(going))
        wait_for(lambda: states and states[-1].k_override == 1.0, what="accepted")
        # Out of order, so rejected, but it asks for less: its k = 0 is in force, and so is
        # its reason.
        late = override(9, 0.0, stamp_ns=going.stamp_ns - 1_000_000, t_r=0.9,
                        reason="stop: d <= S")  # fmt: skip
        publisher.put(encode(late))
        wait_for(lambda: states[-1].applied_k == 0.0, what="stopped on it")
        assert any("(stop: d <= S; rejected as out of order" in note
                   for note in runtime.status().notes)  # fmt: skip


def test_a_replica_whose_clock_lags_still_stops_the_robot(bridge):
    session, states, runtime = bridge
    going = OverrideSource(session, k=1.0, source="fis-a", mode="fis", reason="clear")
    lagging = None
    try:
        wait_for(lambda: states and states[-1].applied_k == 1.0, what="full speed")
        # fis-b's clock is 0.3 s behind, so the gate rejects its every override as stale;
        # it says stop, and the robot stops all the same, naming it.
        lagging = OverrideSource(session, k=0.0, source="fis-b", mode="fis",
                                 reason="stop: d <= S", clock_offset_ns=-300_000_000)  # fmt: skip
        wait_for(lambda: states[-1].applied_k == 0.0, what="stopped on the lagging replica")
        assert runtime.counters.get("overrides_held") >= 1
        wait_for(lambda: any("from fis-b (stop: d <= S; rejected as stale" in n
                             for n in runtime.status().notes), what="the cause named")  # fmt: skip
        lagging.stop()
        wait_for(lambda: states[-1].applied_k == 1.0, what="full speed once it is quiet")
    finally:
        going.stop()
        if lagging is not None:
            lagging.stop()
