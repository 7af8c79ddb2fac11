"""Watchdog, speed governor and override gate of the robot bridge."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.robot_bridge.speed_governor import (
    GovernorMode,
    OverrideGate,
    SpeedGovernor,
    Watchdog,
)

DT = 0.008  # 125 Hz control period
STOP_TIME_S = 0.4
RISE_RATE = 0.5
MS = 1_000_000  # ns


# ================================================================================= watchdog
def test_watchdog_is_zero_until_fed_and_after_timeout():
    watchdog = Watchdog(timeout_s=0.1)
    assert watchdog.k_watchdog(0.0) == 0.0
    assert watchdog.k_watchdog(1e6) == 0.0
    watchdog.feed(10.0)
    assert watchdog.k_watchdog(10.0) == 1.0
    assert watchdog.k_watchdog(10.1) == 1.0
    assert watchdog.k_watchdog(10.1 + 1e-9) == 0.0
    watchdog.feed(9.0)  # an older time must not move the deadline
    assert watchdog.k_watchdog(10.15) == 0.0
    watchdog.feed(10.2)
    assert watchdog.k_watchdog(10.25) == 1.0


def test_watchdog_rejects_bad_arguments():
    with pytest.raises(ValueError):
        Watchdog(timeout_s=0.0)
    with pytest.raises(ValueError):
        Watchdog().feed(math.nan)


# ================================================================================= governor
def run_until(governor: SpeedGovernor, k: float, predicate, max_steps: int = 10_000) -> int:
    """Steps until ``predicate(applied)`` holds; returns how many were needed."""
    for step in range(1, max_steps + 1):
        if predicate(governor.step(k, 1.0, DT)):
            return step
    raise AssertionError("predicate never held")


def test_governor_starts_stopped_and_rises_at_the_rise_rate():
    governor = SpeedGovernor(STOP_TIME_S, RISE_RATE)
    assert governor.mode is GovernorMode.STOPPED
    assert governor.step(1.0, 1.0, DT) == pytest.approx(RISE_RATE * DT)
    assert governor.mode is GovernorMode.REDUCED
    steps = run_until(governor, 1.0, lambda k: k == 1.0)
    assert (steps + 1) * DT == pytest.approx(1.0 / RISE_RATE, abs=DT)
    assert governor.mode is GovernorMode.FULL


def test_decrease_starts_in_the_same_step_and_follows_the_braking_model():
    governor = SpeedGovernor(STOP_TIME_S, RISE_RATE, initial_k=1.0)
    first = governor.step(0.0, 1.0, DT)
    assert first == pytest.approx(1.0 - DT / STOP_TIME_S)
    assert governor.mode is GovernorMode.STOPPING
    steps = run_until(governor, 0.0, lambda k: k == 0.0)
    # A full-speed stop takes stop_time_s: ceil(T_S / dt) steps in all.
    assert steps + 1 == math.ceil(STOP_TIME_S / DT - 1e-9)
    assert governor.mode is GovernorMode.STOPPED


def test_partial_slowdown_stops_at_the_target():
    governor = SpeedGovernor(STOP_TIME_S, RISE_RATE, initial_k=1.0)
    run_until(governor, 0.3, lambda k: k == 0.3)
    assert governor.mode is GovernorMode.REDUCED
    assert governor.step(0.3, 1.0, DT) == 0.3


@pytest.mark.parametrize(
    ("k_override", "k_watchdog", "target"),
    [(math.nan, 1.0, 0.0), (1.0, math.nan, 0.0), (-3.0, 1.0, 0.0), (7.0, 1.0, 1.0),
     (0.6, 0.0, 0.0), (math.inf, 1.0, 0.0), (1.0, -math.inf, 0.0)],
)  # fmt: skip
def test_target_is_the_clipped_minimum_and_non_finite_means_stop(k_override, k_watchdog, target):
    governor = SpeedGovernor(STOP_TIME_S, RISE_RATE, initial_k=0.5)
    governor.step(k_override, k_watchdog, DT)
    assert governor.target == target


def test_after_a_reset_speed_rises_again_from_zero():
    governor = SpeedGovernor(STOP_TIME_S, RISE_RATE, initial_k=1.0)
    governor.reset()
    assert governor.applied == 0.0
    assert governor.step(1.0, 1.0, DT) == pytest.approx(RISE_RATE * DT)


def test_stopping_distance_matches_the_integrated_braking_profile():
    speed_at_full = 0.8  # m/s of some robot point at k = 1
    fine_dt = 1e-4
    for k0 in (1.0, 0.5):
        governor = SpeedGovernor(STOP_TIME_S, RISE_RATE, initial_k=k0)
        distance = 0.0
        while governor.applied > 0.0:
            before = governor.applied
            after = governor.step(0.0, 0.0, fine_dt)
            distance += speed_at_full * (before + after) / 2 * fine_dt
        speed = speed_at_full * k0
        assert distance == pytest.approx(governor.stopping_distance(speed, k0), rel=1e-3)
    assert governor.stopping_distance(1.0) == pytest.approx(STOP_TIME_S / 2)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-0.5, 1.5) | st.just(math.nan), st.sampled_from([0.0, 1.0]),
                  st.floats(1e-6, 0.05) | st.just(0.0)),
        min_size=1, max_size=60,
    )
)  # fmt: skip
def test_governor_rates_never_exceed_the_limits(steps):
    governor = SpeedGovernor(STOP_TIME_S, RISE_RATE, initial_k=0.5)
    for k_override, k_watchdog, dt in steps:
        before = governor.applied
        after = governor.step(k_override, k_watchdog, dt)
        target = governor.target
        assert 0.0 <= after <= 1.0
        assert -dt / STOP_TIME_S - 1e-12 <= after - before <= dt * RISE_RATE + 1e-12
        # Moves towards the target and never past it.
        assert min(before, target) - 1e-12 <= after <= max(before, target) + 1e-12
        if target < before:
            assert after < before or dt == 0.0


# ======================================================================= bridge loop, e2e
def test_applied_k_reaches_zero_within_timeout_plus_stop_time_when_overrides_stop():
    gate, watchdog = OverrideGate(), Watchdog(timeout_s=0.1)
    governor = SpeedGovernor(STOP_TIME_S, rise_rate_per_s=2.0)
    publish_period_ns, control_ns = 20 * MS, int(DT * 1e9)
    last_publish_ns = 3_000 * MS  # the publisher falls silent after this instant
    now_ns, next_publish_ns, seq = 0, 0, 0
    applied_at_silence_deadline = None
    stopped_at_ns = None
    while now_ns < last_publish_ns + 2_000 * MS:
        if now_ns >= next_publish_ns and next_publish_ns <= last_publish_ns:
            accepted, _ = gate.accept(seq, next_publish_ns, 1.0, now_ns, source="safety")
            if accepted:
                watchdog.feed(now_ns / 1e9)
            seq += 1
            next_publish_ns += publish_period_ns
        k = governor.step(1.0, watchdog.k_watchdog(now_ns / 1e9), DT)
        if applied_at_silence_deadline is None and now_ns >= last_publish_ns + 90 * MS:
            applied_at_silence_deadline = k
        if stopped_at_ns is None and now_ns > last_publish_ns and k == 0.0:
            stopped_at_ns = now_ns
        now_ns += control_ns
    assert applied_at_silence_deadline == 1.0  # still inside the watchdog timeout
    assert stopped_at_ns is not None
    bound_ns = last_publish_ns + (0.1 + STOP_TIME_S + DT) * 1e9
    assert stopped_at_ns <= bound_ns


# ===================================================================================== gate
NOW = 10_000 * MS


@pytest.mark.parametrize(
    ("seq", "stamp", "k", "reason"),
    [
        (1, NOW, math.nan, "not a finite number"),
        (1, NOW, math.inf, "not a finite number"),
        (1, NOW, -0.01, "outside [0, 1]"),
        (1, NOW, 1.01, "outside [0, 1]"),
        (1, NOW, "0.5", "not a finite number"),
        (1, NOW, True, "not a finite number"),
        (-1, NOW, 0.5, "seq"),
        (1.0, NOW, 0.5, "seq"),
        (True, NOW, 0.5, "seq"),
        (1, float(NOW), 0.5, "integer nanoseconds"),
        (1, 10**400, 0.5, "beyond int64"),
        (1, -(2**63), 0.5, "beyond int64"),
    ],
)
def test_malformed_overrides_are_rejected(seq, stamp, k, reason):
    accepted, why = OverrideGate().accept(seq, stamp, k, NOW)
    assert not accepted
    assert why.startswith("malformed") and reason in why


def test_stale_and_future_overrides_are_rejected():
    gate = OverrideGate(max_age_ns=100 * MS, future_tolerance_ns=5 * MS)
    assert gate.accept(1, NOW - 101 * MS, 0.5, NOW)[1].startswith("stale")
    assert "future" in gate.accept(2, NOW + 6 * MS, 0.5, NOW)[1]
    assert gate.accept(3, NOW - 100 * MS, 0.5, NOW)[0]  # exactly at the age limit
    assert gate.accept(4, NOW + 4 * MS, 0.5, NOW)[0]  # small clock skew tolerated


def test_duplicates_and_out_of_order_overrides_are_rejected():
    gate = OverrideGate()
    assert gate.accept(5, NOW - 20 * MS, 0.5, NOW) == (True, "accepted")
    assert gate.accept(6, NOW - 10 * MS, 0.4, NOW)[0]
    duplicate = gate.accept(6, NOW - 10 * MS, 0.4, NOW)
    assert not duplicate[0] and "duplicate" in duplicate[1]
    late = gate.accept(5, NOW - 20 * MS, 0.5, NOW)  # delayed copy of an older message
    assert not late[0] and "out of order" in late[1]
    # Higher sequence number but older stamp: acting on it would go back in time.
    assert not gate.accept(9, NOW - 15 * MS, 0.5, NOW)[0]
    assert gate.accept(7, NOW - 10 * MS, 0.3, NOW)[0]  # same stamp, next seq: fine


def test_restarted_source_is_accepted_only_with_a_newer_stamp():
    gate = OverrideGate()
    assert gate.accept(1000, NOW - 30 * MS, 0.8, NOW)[0]
    restarted = gate.accept(0, NOW - 10 * MS, 0.2, NOW)
    assert restarted[0] and "restart" in restarted[1]
    assert gate.accept(1, NOW - 5 * MS, 0.2, NOW)[0]
    # A message from before the restart is now out of order despite its high seq.
    assert not gate.accept(1001, NOW - 25 * MS, 0.8, NOW)[0]
    # A reset sequence with an old stamp is a replay, not a restart.
    assert not gate.accept(0, NOW - 40 * MS, 0.8, NOW)[0]


def test_sources_are_ordered_independently():
    gate = OverrideGate()
    assert gate.accept(10, NOW - 5 * MS, 0.5, NOW, source="a")[0]
    assert gate.accept(1, NOW - 50 * MS, 0.5, NOW, source="b")[0]
    assert not gate.accept(1, NOW - 50 * MS, 0.5, NOW, source="b")[0]


messages = st.lists(
    st.tuples(st.integers(0, 20), st.integers(-150, 10), st.floats(0.0, 1.0),
              st.sampled_from(["a", "b"])),
    max_size=40,
)  # fmt: skip


@settings(max_examples=80, deadline=None)
@given(messages)
def test_accepted_overrides_are_fresh_and_strictly_ordered(stream):
    gate = OverrideGate(max_age_ns=100 * MS, future_tolerance_ns=5 * MS)
    last: dict[str, tuple[int, int]] = {}
    for seq, offset_ms, k, source in stream:
        stamp = NOW + offset_ms * MS
        accepted, _ = gate.accept(seq, stamp, k, NOW, source=source)
        if accepted:
            assert stamp - NOW <= 5 * MS and NOW - stamp <= 100 * MS
            if source in last:
                previous_stamp, previous_seq = last[source]
                assert stamp > previous_stamp or (stamp == previous_stamp and seq > previous_seq)
            last[source] = (stamp, seq)
