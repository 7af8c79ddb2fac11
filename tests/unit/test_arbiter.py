import pytest

from services.robot_bridge.arbiter import MAX_SOURCES, InForce, OverrideArbiter

MS = 1_000_000


VALID_S = 0.158  # T_R 0.15 s plus one 125 Hz control period


def _arbiter() -> OverrideArbiter:
    return OverrideArbiter(watchdog_timeout_s=0.1, max_age_ns=100 * MS)


def _offer(arbiter, source, seq, stamp, k, source_stamp, now_stamp, now_s, valid_s=VALID_S):
    return arbiter.offer(source, seq, stamp, k, source_stamp, now_stamp, now_s,
                         measurement_valid_s=valid_s)  # fmt: skip


def test_nothing_received_means_stop():
    arbiter = _arbiter()
    assert arbiter.k_watchdog(0.0) == 0.0 and arbiter.k_override(0.0) == 0.0
    assert arbiter.age_s(0.0) is None


def test_minimum_of_the_fresh_sources_and_a_dead_replica_drops_out():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    assert _offer(arbiter, "fis-a", 1, t0, 0.9, t0, t0, 1.0).accepted
    assert _offer(arbiter, "fis-b", 1, t0, 0.4, t0, t0, 1.0).accepted
    assert arbiter.k_override(1.05) == 0.4
    # Only fis-a keeps publishing: once fis-b's watchdog expires, fis-a's k is in force.
    t1 = t0 + 80 * MS
    assert _offer(arbiter, "fis-a", 2, t1, 0.9, t1, t1, 1.08).accepted
    assert arbiter.k_override(1.12) == 0.9 and arbiter.k_watchdog(1.12) == 1.0
    assert arbiter.k_watchdog(1.19) == 0.0 and arbiter.k_override(1.19) == 0.0


def test_watchdog_counts_from_when_the_override_was_made():
    arbiter = _arbiter()
    made = 1_000 * MS
    received = made + 90 * MS  # delivered late, but not yet stale
    assert _offer(arbiter, "fis", 1, made, 1.0, made, received, 5.0).accepted
    assert arbiter.k_watchdog(5.0 + 0.009) == 1.0
    assert arbiter.k_watchdog(5.0 + 0.011) == 0.0


def test_a_rejected_override_asking_for_less_speed_still_lowers_k():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    _offer(arbiter, "fis", 5, t0, 1.0, t0, t0, 1.0)
    verdict = _offer(arbiter, "fis", 4, t0 - MS, 0.2, t0, t0 + MS, 1.001)
    assert not verdict.accepted and verdict.held
    assert arbiter.k_override(1.002) == 0.2
    # ...but a rejected one asking for more never raises it.
    verdict = _offer(arbiter, "fis", 3, t0 - 2 * MS, 1.0, t0, t0 + MS, 1.002)
    assert not verdict.accepted
    assert arbiter.k_override(1.003) == 0.2


def test_a_wall_clock_step_back_stops_the_robot():
    arbiter = _arbiter()
    t0 = 10_000 * MS
    assert _offer(arbiter, "fis", 1, t0, 1.0, t0, t0, 1.0).accepted
    # The wall clock steps 5 s back: new overrides look older than the last one and are
    # rejected; the watchdog runs on the monotonic clock and stops the robot on time.
    back = t0 - 5_000 * MS
    for i in range(1, 10):
        stamp = back + i * 20 * MS
        assert not _offer(arbiter, "fis", 1 + i, stamp, 1.0, stamp, stamp, 1.0 + 0.02 * i).accepted
    assert arbiter.k_watchdog(1.0 + 0.11) == 0.0


def test_malformed_never_lowers_or_feeds():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    _offer(arbiter, "fis", 1, t0, 0.8, t0, t0, 1.0)
    verdict = _offer(arbiter, "fis", 2, t0 + MS, float("nan"), t0, t0 + MS, 1.001)
    assert not verdict.accepted and not verdict.held
    assert arbiter.k_override(1.002) == 0.8


def test_an_override_holds_only_while_its_measurement_is_within_t_r():
    arbiter = _arbiter()
    capture = 1_000 * MS
    made = capture + 140 * MS  # a heartbeat re-deciding on a measurement 140 ms old
    assert _offer(arbiter, "fis", 1, made, 1.0, capture, made, 5.0).accepted
    assert arbiter.k_override(5.017) == 1.0 and not arbiter.measurement_expired(5.017)
    # 158 ms after the capture the measurement no longer covers the robot's motion: stop,
    # while the watchdog (fed 19 ms ago) still counts the source as alive.
    assert arbiter.k_override(5.019) == 0.0 and arbiter.k_watchdog(5.019) == 1.0
    assert arbiter.measurement_expired(5.019)


def test_a_non_finite_validity_expires_at_once():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    assert _offer(arbiter, "fis", 1, t0, 1.0, t0, t0, 1.0, valid_s=float("nan")).accepted
    assert arbiter.k_override(1.001) == 0.0


def test_the_source_stamp_is_that_of_the_override_in_force():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    _offer(arbiter, "fis-a", 1, t0, 0.3, t0 - 40 * MS, t0, 1.0)
    _offer(arbiter, "fis-b", 1, t0 + MS, 0.9, t0 - 10 * MS, t0 + MS, 1.001)
    assert arbiter.source_stamp_ns(1.002) == t0 - 40 * MS  # fis-a's k = 0.3 is in force
    assert arbiter.in_force(1.002).source == "fis-a"
    assert arbiter.in_force(1.2) is None  # both watchdogs expired


def test_a_capture_stamped_after_its_override_does_not_lengthen_the_hold():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    # Valid 50 ms from the capture, which claims to be 500 ms newer than the override.
    assert _offer(arbiter, "fis", 1, t0, 1.0, t0 + 500 * MS, t0, 1.0, valid_s=0.05).accepted
    assert arbiter.k_override(1.049) == 1.0
    assert arbiter.k_override(1.051) == 0.0, "counted from the override's own stamp"


def test_a_replica_whose_every_override_is_stale_still_holds_the_robot():
    arbiter = _arbiter()
    t0, now_s = 1_000 * MS, 1.0
    assert _offer(arbiter, "fis-a", 1, t0, 1.0, t0, t0, now_s).accepted
    # fis-b's clock is 150 ms behind: every override of its is stale, and it asks to stop.
    verdict = _offer(arbiter, "fis-b", 1, t0 - 150 * MS, 0.0, t0 - 160 * MS, t0, now_s)
    assert not verdict.accepted and verdict.reason.startswith("stale") and verdict.held
    assert arbiter.k_override(now_s + 0.05) == 0.0
    in_force = arbiter.in_force(now_s + 0.05)
    assert in_force.source == "fis-b" and in_force.rejection.reason.startswith("stale")
    assert arbiter.source_stamp_ns(now_s + 0.05) == t0 - 160 * MS
    # For one watchdog timeout from its receipt; then fis-a's k is in force again.
    t1 = t0 + 90 * MS
    assert _offer(arbiter, "fis-a", 2, t1, 1.0, t1, t1, now_s + 0.09).accepted
    assert arbiter.k_override(now_s + 0.099) == 0.0
    assert arbiter.k_override(now_s + 0.11) == 1.0
    assert arbiter.in_force(now_s + 0.11) == InForce("fis-a", None)


def test_a_hold_never_moves_the_robot_and_never_raises_k():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    # A stale override alone, asking for full speed: nothing is fresh, the robot stays.
    assert _offer(arbiter, "fis-b", 1, t0 - 150 * MS, 1.0, t0, t0, 1.0).held
    assert arbiter.k_watchdog(1.01) == 0.0 and arbiter.k_override(1.01) == 0.0
    assert arbiter.in_force(1.01) is None
    # With a fresh source at 0.3, the hold at 1.0 changes nothing.
    assert _offer(arbiter, "fis-a", 1, t0, 0.3, t0, t0, 1.01).accepted
    assert arbiter.k_override(1.02) == 0.3 and arbiter.in_force(1.02).source == "fis-a"


def test_a_hold_ends_with_its_sources_next_accepted_override():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    _offer(arbiter, "fis-a", 1, t0, 1.0, t0, t0, 1.0)
    assert _offer(arbiter, "fis-b", 1, t0 - 150 * MS, 0.0, t0, t0, 1.0).held
    t1 = t0 + 10 * MS
    assert _offer(arbiter, "fis-b", 2, t1, 0.8, t1, t1, 1.01).accepted
    assert arbiter.k_override(1.02) == 0.8 and arbiter.in_force(1.02) == InForce("fis-b", None)


def test_a_source_gone_quiet_still_holds_with_its_late_stop():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    _offer(arbiter, "fis-a", 1, t0, 1.0, t0, t0, 1.0)
    _offer(arbiter, "fis-b", 1, t0, 1.0, t0, t0, 1.0)
    t1 = t0 + 150 * MS
    assert _offer(arbiter, "fis-a", 2, t1, 1.0, t1, t1, 1.15).accepted
    # fis-b's watchdog has expired; its override made at t0 + 20 ms arrives 130 ms late.
    verdict = _offer(arbiter, "fis-b", 2, t0 + 20 * MS, 0.0, t0 + 20 * MS, t1, 1.15)
    assert verdict.held
    assert arbiter.k_override(1.16) == 0.0


def test_a_malformed_override_holds_nothing():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    _offer(arbiter, "fis-a", 1, t0, 1.0, t0, t0, 1.0)
    verdict = _offer(arbiter, "fis-b", 1, t0, float("nan"), t0, t0, 1.0)
    assert not verdict.accepted and not verdict.held
    assert arbiter.k_override(1.01) == 1.0


@pytest.mark.parametrize("lag_ms", [95, 99, 101, 300])
def test_a_lagging_replica_stops_the_robot_between_its_overrides_too(lag_ms):
    # Under the stale age (100 ms) its overrides are accepted, but fresh for only 100 - lag
    # ms of each 20; over it they are rejected, and each one must renew the hold.
    arbiter = _arbiter()
    t0 = 10_000 * MS
    in_force = []
    for t_ms in range(0, 1000, 4):  # overrides every 20 ms, decisions every 8 ms
        now_ns, now_s = t0 + t_ms * MS, (t0 + t_ms * MS) / 1e9
        if t_ms % 20 == 0:
            _offer(arbiter, "fis-a", t_ms, now_ns, 1.0, now_ns, now_ns, now_s)
            lagged = now_ns - lag_ms * MS
            _offer(arbiter, "fis-b", t_ms, lagged, 0.0, lagged, now_ns, now_s)
        if t_ms % 8 == 0:
            in_force.append(arbiter.k_override(now_s))
    assert max(in_force) == 0.0


def test_a_rejection_asking_for_more_neither_lifts_the_limit_nor_goes_unheard():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    # fis-b, 120 ms behind, says 0 once and then 0.5 every 20 ms; fis-a is fresh at 1.
    in_force = {}
    for t_ms in range(0, 200, 4):
        now_ns, now_s = t0 + t_ms * MS, (t0 + t_ms * MS) / 1e9
        if t_ms % 20 == 0:
            _offer(arbiter, "fis-a", t_ms, now_ns, 1.0, now_ns, now_ns, now_s)
            lagged = now_ns - 120 * MS
            verdict = _offer(arbiter, "fis-b", t_ms, lagged, 0.0 if t_ms == 0 else 0.5,
                             lagged, now_ns, now_s)  # fmt: skip
            assert verdict.held
        in_force[t_ms] = arbiter.k_override(now_s)
    assert all(k == 0.0 for t, k in in_force.items() if t <= 96)
    assert all(k == 0.5 for t, k in in_force.items() if t >= 104)


def test_a_held_future_dated_stop_is_not_lifted_by_an_older_override():
    """A source's k = 0 dated 6 ms ahead (rejected, held), then its k = 1 made before it
    (reordered): the stop is its newest word and holds for a watchdog timeout."""
    arbiter = _arbiter()
    t0 = 1_000 * MS
    _offer(arbiter, "fis", 1, t0, 1.0, t0, t0, 1.0)
    assert _offer(arbiter, "fis", 2, t0 + 14 * MS, 0.0, t0, t0 + 8 * MS, 1.008).held
    assert _offer(arbiter, "fis", 3, t0 + 12 * MS, 1.0, t0, t0 + 16 * MS, 1.016).accepted
    assert arbiter.k_override(1.017) == 0.0
    # One made after the held stop answers it at once.
    t1 = t0 + 20 * MS
    assert _offer(arbiter, "fis", 4, t1, 0.7, t1, t1, 1.02).accepted
    assert arbiter.k_override(1.021) == 0.7


def test_a_source_unheard_for_two_timeouts_is_forgotten_and_its_replay_is_stale():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    _offer(arbiter, "fis-old", 7, t0, 1.0, t0, t0, 1.0)
    # A restart: a new source name, 0.25 s later. The old one is gone from every period's scan.
    t1 = t0 + 250 * MS
    assert _offer(arbiter, "fis-new", 1, t1, 0.6, t1, t1, 1.25).accepted
    assert [name for name, _ in arbiter._snapshot()] == ["fis-new"]
    # A replay of its last override now is stale, forgotten ordering or not.
    assert not _offer(arbiter, "fis-old", 7, t0, 1.0, t0, t1, 1.25).accepted
    assert arbiter.k_override(1.251) == 0.6
    assert arbiter.age_s(1.26) == pytest.approx(0.01)


def test_more_sources_than_the_bridge_takes_stop_the_robot():
    arbiter = _arbiter()
    t0 = 1_000 * MS
    for i in range(MAX_SOURCES):
        assert _offer(arbiter, f"fis-{i}", 1, t0, 1.0, t0, t0, 1.0).accepted
    verdict = _offer(arbiter, "one-too-many", 1, t0, 1.0, t0, t0, 1.0)
    assert not verdict.accepted and "beyond 16" in verdict.reason
    assert arbiter.crowded(1.05)
    assert arbiter.k_override(1.05) == 0.0 and arbiter.k_watchdog(1.05) == 0.0
    t1 = t0 + 110 * MS
    _offer(arbiter, "fis-0", 2, t1, 1.0, t1, t1, 1.11)
    assert not arbiter.crowded(1.11) and arbiter.k_override(1.11) == 1.0
