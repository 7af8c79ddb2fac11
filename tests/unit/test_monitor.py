"""The safety decision: fail-safe on missing, stale or invalid input; S and k otherwise."""

import math
from dataclasses import replace

import numpy as np
import pytest

from services.safety_fis.monitor import (
    ClosestMeasurement,
    MonitorConfig,
    ReachPrediction,
    RobotStatus,
    SafetyMonitor,
    velocity_sigma,
)
from services.safety_fis.separation import SeparationParameters
from services.sensor_fusion.tracking import ClosestPointTracker


def _robot(stamp_s: float, stop_time_s: float, **kwargs) -> RobotStatus:
    """A robot state of the demo cell's bridge: k rises at 2/s, a 125 Hz control period."""
    return RobotStatus(stamp_s, stop_time_s, **{"rise_rate_per_s": 2.0, "control_period_s": 0.008,
                                                **kwargs})  # fmt: skip


ROBOT = _robot(stamp_s=10.0, stop_time_s=0.3)
# A robot whose path hardly speeds up: S's robot terms are the measured speed's, over T_R and
# a control period (the ISO examples' figures, give or take 8 ms of v_R).
STEADY = {"robot_max_acceleration_m_s2": 1e-9}


def _closest(distance=1.0, v_h=(0.0, 0.0, 0.0), v_r=(0.0, 0.0, 0.0), temperature=34.0,
             capture_s=9.98, velocity_sigma=0.1, robot_k=1.0):  # fmt: skip
    # The human on the x axis at `distance` from the robot point at the origin, on a track
    # that has measured their velocity (a standard deviation of 0.1 m/s), the robot at
    # `robot_k` in the state of the capture.
    return ClosestMeasurement(
        capture_s=capture_s, present=True, distance_m=distance,
        human_point=np.array([distance, 0.0, 0.0]), human_velocity=np.array(v_h, float),
        robot_point=np.zeros(3), robot_velocity=np.array(v_r, float), temperature_c=temperature,
        human_velocity_sigma=velocity_sigma, robot_k=robot_k, robot_state_s=capture_s,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("closest", "robot", "now", "reason"),
    [
        (None, ROBOT, 10.0, "no closest-point measurement"),
        (_closest(capture_s=9.8), ROBOT, 10.0, "closest point 0.200 s old"),
        (_closest(), None, 10.0, "no robot state"),
        (_closest(), _robot(9.9, 0.3), 10.0, "robot state 0.100 s old"),
        (_closest(distance=math.nan), ROBOT, 10.0, "invalid input"),
        (_closest(v_h=(math.inf, 0, 0)), ROBOT, 10.0, "invalid input"),
        (_closest(capture_s=math.nan), ROBOT, 10.0, "closest point nan s old"),
        (_closest(capture_s=10.02), ROBOT, 10.0, "closest point stamped 0.020 s in the future"),
        (_closest(), _robot(10.5, 0.3), 10.0, "robot state stamped 0.500 s in the future"),
    ],
)
def test_missing_stale_or_invalid_input_stops_the_robot(closest, robot, now, reason):
    decision = SafetyMonitor().decide(closest, robot, now)
    assert decision.k == 0.0 and decision.mode == "fail_safe"
    assert decision.reason.startswith(reason)


def test_a_measurement_older_than_t_r_stops_the_robot_within_the_timeout():
    monitor = SafetyMonitor(MonitorConfig(separation=SeparationParameters(t_r=0.1)))
    decision = monitor.decide(_closest(capture_s=9.88), ROBOT, 10.0)  # 0.12 s < 0.15 s timeout
    assert decision.k == 0.0 and decision.reason.startswith("closest point 0.120 s old")
    assert "timeout 0.100 s" in decision.reason


def test_a_robot_path_that_cannot_be_measured_against_a_prediction_stops_the_robot():
    broken = _robot(10.0, 0.3, spheres_ahead=np.zeros((0, 4)))
    decision = SafetyMonitor().decide(_closest(distance=1.2), broken, 10.0,
                                      ReachPrediction(9.98, 1))  # fmt: skip
    assert decision.k == 0.0 and decision.reason.startswith("invalid input: robot path")


def test_nobody_in_view_is_full_speed():
    decision = SafetyMonitor().decide(ClosestMeasurement(9.99, present=False), ROBOT, 10.0)
    assert decision.k == 1.0 and decision.terms is None and decision.reason == "no person in view"


def _lost_frames(monitor, first_s, count, make=lambda t: ClosestMeasurement(t, present=False)):
    """k of `count` frames at 30 Hz from `first_s` on, each decided as it arrives."""
    ks = []
    for i in range(count):
        t = first_s + i / 30
        ks.append(monitor.decide(make(t), _robot(t + 0.005, 0.3), t + 0.01).k)
    return ks


def test_a_person_lost_from_view_near_the_robot_holds_it_stopped_for_a_while():
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    assert monitor.decide(_closest(distance=0.6, capture_s=9.98), ROBOT, 10.0).k < 1.0
    ks = _lost_frames(monitor, 10.0, 40)
    assert ks[:31] == [0.0] * 31, "held for 1 s of frames without the person"
    assert ks[31:] == [1.0] * 9
    # One lost far from the robot (beyond nu*S) is not held.
    assert monitor.decide(_closest(distance=3.0, capture_s=20.0), _robot(20.0, 0.3),
                          20.0).k == 1.0  # fmt: skip
    assert _lost_frames(monitor, 20.05, 3) == [1.0] * 3


def test_a_far_cluster_seen_while_the_near_person_is_hidden_does_not_end_the_hold():
    monitor = SafetyMonitor()
    monitor.decide(_closest(distance=0.6, capture_s=9.98), ROBOT, 10.0)
    # Another cluster 2.5 m away: the person 0.6 m away cannot have got there in 1/30 s.
    far = _lost_frames(monitor, 10.0, 5, lambda t: _closest(distance=2.5, capture_s=t))
    assert far == [0.0] * 5


def test_someone_nearer_seen_while_the_person_is_lost_does_not_end_the_hold():
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0, **STEADY))
    coming = _closest(distance=0.6, v_h=(-2.0, 0.0, 0.0), capture_s=9.98)
    assert monitor.decide(coming, ROBOT, 10.0).k == 0.0
    # Gone for two frames, then someone standing 0.5 m away: as near as the person could
    # have come, but their own S (standing still) does not cover a hidden person still
    # coming at 2.0 m/s.
    ks = _lost_frames(monitor, 10.0, 34, lambda t: ClosestMeasurement(t, present=False)
                      if t < 10.05 else _closest(distance=0.5, capture_s=t))  # fmt: skip
    assert ks[:31] == [0.0] * 31
    assert ks[31] > 0.0


def test_someone_in_view_who_could_be_the_hidden_person_does_not_end_the_hold_early():
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    monitor.decide(_closest(distance=0.45, capture_s=9.98), ROBOT, 10.0)
    # A cluster 1.2 m away: the person could have walked there after 0.33 s, or still be
    # hidden 0.45 m away, so the whole hold runs, not 0.33 s of it.
    ks = _lost_frames(monitor, 10.0, 34, lambda t: _closest(distance=1.2, capture_s=t))
    assert ks[:31] == [0.0] * 31
    assert ks[31] > 0.0


@pytest.mark.parametrize("gap", ["no measurement", "invalid distance", "stale robot state"])
def test_a_cluster_seen_after_a_gap_without_the_person_does_not_vouch_for_them(gap):
    """0.45 m, then 0.34 s without a valid look at them, then a cluster at 1.2 m: within
    2.0 m/s of where they were, but after a gap anyone could be, so they are lost."""
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0, closest_timeout_s=0.15))
    monitor.decide(_closest(distance=0.45, capture_s=9.98), ROBOT, 10.0)
    for i in range(1, 11):
        t = 10.0 + i / 30
        if gap == "invalid distance":
            monitor.decide(_closest(distance=math.nan, capture_s=t), _robot(t, 0.3), t)
        elif gap == "stale robot state":
            stale = monitor.decide(_closest(distance=1.2, capture_s=t), _robot(9.9, 0.3), t)
            assert stale.reason.startswith("robot state")
    after = monitor.decide(_closest(distance=1.2, capture_s=10.34), _robot(10.34, 0.3),
                           10.35)  # fmt: skip
    assert after.k == 0.0 and after.reason.startswith("person lost from view 0.45 m")


def test_a_gap_in_the_measurements_counts_as_at_most_the_closest_timeout():
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0, closest_timeout_s=0.15))
    monitor.decide(_closest(distance=0.6, capture_s=9.98), ROBOT, 10.0)
    assert _lost_frames(monitor, 10.0, 20) == [0.0] * 20  # 0.63 s of frames without them
    # Perception silent for 2 s (the monitor stops on the stale input meanwhile): the gap
    # counts as 0.15 s, so 0.22 s of frames are still needed (7 frames), not 1.37 s.
    assert _lost_frames(monitor, 12.6, 30) == [0.0] * 7 + [1.0] * 23


def test_sparse_measurements_without_the_person_do_not_hold_forever():
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0, closest_timeout_s=0.15))
    monitor.decide(_closest(distance=0.6, capture_s=9.98), ROBOT, 10.0)
    # Every 0.2 s (each fresh when decided), nobody: each gap counts 0.15 s, so the hold
    # ends after about 1 / 0.15 measurements instead of starting again at each.
    ks = [monitor.decide(ClosestMeasurement(t, present=False), _robot(t, 0.3), t + 0.01).k
          for t in 10.0 + 0.2 * np.arange(12)]  # fmt: skip
    assert ks == [0.0] * 7 + [1.0] * 5


def test_a_person_stopped_on_as_invalid_input_is_held_for_when_they_vanish():
    monitor = SafetyMonitor()
    bad = _closest(distance=0.3, capture_s=9.98, v_h=(math.nan, 0.0, 0.0))
    assert monitor.decide(bad, ROBOT, 10.0).reason.startswith("invalid input")
    gone = monitor.decide(ClosestMeasurement(9.99, present=False), ROBOT, 10.0)
    assert gone.reason.startswith("person lost from view 0.30 m")


def test_a_person_seen_while_the_robot_state_is_stale_is_held_for_when_they_vanish():
    """The bridge's state stalls while the person walks up (stopped on the stale state);
    it comes back in the frame where perception loses them, 0.3 m from the robot."""
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    stalled = _robot(9.95, 0.3)
    for i, distance in enumerate((1.2, 0.9, 0.6, 0.3)):
        capture = 10.0 + i / 30
        decision = monitor.decide(_closest(distance=distance, capture_s=capture), stalled,
                                  capture + 0.01)  # fmt: skip
        assert decision.k == 0.0 and decision.reason.startswith("robot state")
    ks = _lost_frames(monitor, 10.0 + 4 / 30, 32)
    assert ks[:30] == [0.0] * 30 and ks[-1] == 1.0
    # Without any robot state yet, likewise.
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    assert monitor.decide(_closest(distance=0.3), None, 10.0).reason == "no robot state yet"
    assert _lost_frames(monitor, 10.0, 1) == [0.0]


def test_a_hold_runs_on_while_the_robot_state_is_stale_and_ends_on_a_sighting_then():
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    assert monitor.decide(_closest(distance=0.4, capture_s=9.98), ROBOT, 10.0).k < 1.0
    # Lost, then seen far away (3 m) only while the robot state is stale, to the hold's end.
    for i in range(31):
        t = 10.0 + i / 30
        seen = ClosestMeasurement(t, present=False) if i < 2 else _closest(3.0, capture_s=t)
        assert monitor.decide(seen, _robot(t - 0.1, 0.3), t + 0.01).k == 0.0
    # No usable robot state, no telling how near they were: hidden at once, held for again.
    assert _lost_frames(monitor, 10.0 + 31 / 30, 3) == [0.0] * 3


def test_a_person_seen_near_during_the_hold_is_held_for_when_lost_again():
    """0.4 m, hidden, seen at 0.4 m all through the hold, hidden again when it runs out (the
    arm in the way, say): seen 0.4 m away 1/30 s before, they are held for again."""
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    assert monitor.decide(_closest(distance=0.4, capture_s=9.98), ROBOT, 10.0).k < 1.0
    flicker = lambda t: (ClosestMeasurement(t, present=False) if t < 10.02 or t > 11.02  # noqa: E731
                         else _closest(distance=0.4, capture_s=t))  # fmt: skip
    ks = _lost_frames(monitor, 10.0, 40, flicker)
    assert ks == [0.0] * 40, "the hold ends at 11.03 s on the sighting at 11.0 s: held again"
    # Seen far from the robot in the hold instead, they are not held for at its end.
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    monitor.decide(_closest(distance=0.4, capture_s=9.98), ROBOT, 10.0)
    far = lambda t: (ClosestMeasurement(t, present=False) if t < 10.02 or t > 11.02  # noqa: E731
                     else _closest(distance=3.0, capture_s=t))  # fmt: skip
    assert _lost_frames(monitor, 10.0, 40, far)[31:] == [1.0] * 9


def _nobody_after_start(hold: bool) -> list:
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    if hold:
        monitor.hold_at_start()
    first = monitor.decide(ClosestMeasurement(9.99, present=False), ROBOT, 10.0)
    return [first, *_lost_frames(monitor, 10.02, 32)]


def test_a_monitor_holding_at_start_holds_for_a_lost_persons_time():
    # The service's monitor may be a restart into a running cell: a person the process
    # before held the robot for, lost beside it, is not on record any more.
    first, *ks = _nobody_after_start(hold=True)
    assert first.k == 0.0 and first.reason.startswith("starting: held for 1.0 s")
    assert ks[:30] == [0.0] * 30 and ks[-1] == 1.0
    first, *ks = _nobody_after_start(hold=False)  # the scenario runner's: no hold
    assert first.k == 1.0 and ks == [1.0] * 32


def test_a_sighting_early_in_the_hold_does_not_carry_over():
    # Seen near once, early in the hold, then never again: a flickering cluster within
    # nu*S must not hold the robot without end.
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    monitor.decide(_closest(distance=0.4, capture_s=9.98), ROBOT, 10.0)
    once = lambda t: (_closest(distance=0.4, capture_s=t) if 10.3 < t < 10.34  # noqa: E731
                      else ClosestMeasurement(t, present=False))  # fmt: skip
    assert _lost_frames(monitor, 10.0, 40, once)[31:] == [1.0] * 9


def _approaching(distance, speed=0.0, sigma=0.1, temperature=34.0):
    return _closest(distance=distance, v_h=(-speed, 0.0, 0.0), velocity_sigma=sigma,
                    temperature=temperature)  # fmt: skip


@pytest.mark.parametrize(
    ("first", "second"),
    [(_approaching(1.0), _approaching(1.05, speed=1.6)),  # further, but coming
     (_approaching(1.0, temperature=22.0), _approaching(1.0, speed=1.6)),
     (_approaching(1.0), _approaching(1.02, sigma=1.6))],  # a new track: the ISO speed
)  # fmt: skip
def test_of_replicas_measurements_of_one_capture_the_least_k_is_taken(first, second):
    ks = [SafetyMonitor().decide(m, ROBOT, 10.0).k for m in (first, second)]
    assert ks[1] < ks[0]  # the nearer or colder is not the riskier
    for order in ((first, second), (second, first)):
        decision, chosen = SafetyMonitor().decide_least(list(order), ROBOT, 10.0)
        assert decision.k == min(ks) and order[chosen] is second


def test_replicas_that_disagree_whether_anyone_is_there_stop_the_robot():
    nobody = ClosestMeasurement(9.98, present=False)
    for order in ((_closest(distance=0.6), nobody), (nobody, _closest(distance=0.6))):
        decision, _ = SafetyMonitor().decide_least(list(order), ROBOT, 10.0)
        assert decision.k < 1.0


def test_a_replica_that_sees_nobody_near_does_not_clear_anothers_near_sighting():
    """Two replicas of one capture: one sees the person coming fast at 0.85 m (k = 0), the
    other the same person standing at 0.92 m (k = 1). Hidden from both next, they are held
    for, whichever replica was decided first."""
    coming = _closest(distance=0.85, v_h=(-1.6, 0.0, 0.0), robot_k=0.0)  # the robot stopped
    standing = _closest(distance=0.92, robot_k=0.0)
    assert SafetyMonitor().decide(standing, ROBOT, 10.0).k == 1.0
    for order in ((coming, standing), (standing, coming)):
        monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
        assert monitor.decide_least(list(order), ROBOT, 10.0)[0].k == 0.0
        gone = ClosestMeasurement(10.013, present=False)
        decision, _ = monitor.decide_least([gone, gone], _robot(10.02, 0.3), 10.023)
        assert decision.k == 0.0 and decision.reason.startswith("person lost from view 0.85 m")


@pytest.mark.parametrize("reading_c", [0.0, -40.0, 95.0, math.nan, None])
def test_an_implausible_temperature_counts_as_unknown(reading_c):
    """A dead or unmapped thermal pixel is no cold surface: taken as cold it would lower
    alpha (rule 5); it is the unknown reading, skin."""
    approaching = dict(distance=0.9, v_h=(-1.0, 0.0, 0.0), v_r=(-0.4, 0.0, 0.0))
    unknown = SafetyMonitor().decide(_closest(**approaching, temperature=None), ROBOT, 10.0)
    decision = SafetyMonitor().decide(_closest(**approaching, temperature=reading_c), ROBOT, 10.0)
    assert decision.temperature_c == 36.0 and decision.k == unknown.k
    cold = SafetyMonitor().decide(_closest(**approaching, temperature=21.0), ROBOT, 10.0)
    assert cold.k > decision.k  # a plausible cold reading still counts


@pytest.mark.parametrize("hold_s", [math.nan, math.inf, -1.0])
def test_the_hold_must_be_finite(hold_s):
    with pytest.raises(ValueError, match="lost_person_hold_s"):
        MonitorConfig(lost_person_hold_s=hold_s)


def test_the_lost_person_hold_reason_names_where_the_person_was():
    monitor = SafetyMonitor()
    monitor.decide(_closest(distance=0.6, capture_s=9.98), ROBOT, 10.0)
    decision = monitor.decide(ClosestMeasurement(9.99, present=False), ROBOT, 10.0)
    assert decision.mode == "fail_safe"
    assert decision.reason == "person lost from view 0.60 m from the robot 0.01 s ago"


def test_constant_mode_is_the_iso_baseline():
    monitor = SafetyMonitor(MonitorConfig(mode="constant", **STEADY))
    # Robot moving towards the human at 0.5 m/s on a steady path at full speed, the ISO
    # example's figures: S ~ 1.20 m (and 4 mm for the control period).
    closest = _closest(distance=1.5, v_r=(0.5, 0, 0))
    decision = monitor.decide(closest, ROBOT, 10.0)
    assert decision.terms.s == pytest.approx(1.198 + 0.5 * 0.008, abs=1e-3)
    assert 0.0 < decision.k < 1.0 and decision.mode == "constant"
    fresh = SafetyMonitor(MonitorConfig(mode="constant", **STEADY))
    assert fresh.decide(_closest(distance=1.1, v_r=(0.5, 0, 0)), ROBOT, 10.0).k == 0.0
    fresh = SafetyMonitor(MonitorConfig(mode="constant", **STEADY))
    assert fresh.decide(_closest(distance=2.5, v_r=(0.5, 0, 0)), ROBOT, 10.0).k == 1.0


def test_s_covers_the_robot_speeding_up_before_it_stops():
    def terms(closest, **config):
        return (
            SafetyMonitor(MonitorConfig(mode="constant", **config))
            .decide(closest, ROBOT, 10.0)
            .terms
        )

    steady = terms(_closest(distance=1.5, v_r=(0.5, 0, 0)), **STEADY)
    # At k = 0.5, the governor free to raise k by 2/s, a period (8 ms) at a time: within T_R
    # and a control period (0.158 s) k rises by up to 0.016 + 0.316, and the speed by up to
    # that times the 1 m/s (0.5 / 0.5) of its path; the stop brakes from k 0.832.
    rising = terms(_closest(distance=1.5, v_r=(0.5, 0, 0), robot_k=0.5), **STEADY)
    travel = 0.5 * 0.158 + 0.016 * 0.158 + 2.0 * 0.158**2 / 2
    assert rising.v_r * rising.t_r == pytest.approx(travel, rel=0.01)
    assert rising.b == pytest.approx(1.0 * 0.832**2 * 0.3 / 2, rel=1e-3)
    assert rising.s > steady.s + 0.04
    # Its path speeding up at 4 m/s^2 (the default): by the end of the stop the path may
    # be at its 1 m/s top speed, so B is the stop from full speed.
    accelerating = terms(_closest(distance=1.5, v_r=(0.5, 0, 0)))
    assert accelerating.b == pytest.approx(1.0 * 0.3 / 2)
    assert accelerating.v_r * accelerating.t_r == pytest.approx(
        0.5 * 0.158 + 4.0 * 0.158**2 / 2, rel=0.03
    )
    # A state that says nothing of k: top speed throughout.
    unknown = terms(_closest(distance=1.5, v_r=(0.5, 0, 0), robot_k=None))
    assert unknown.v_r * unknown.t_r == pytest.approx(0.158) and unknown.b == pytest.approx(0.15)
    # A state 20 ms after the capture: the robot may have been at top speed until then.
    later = replace(_closest(distance=1.5, v_r=(0.5, 0, 0)), robot_state_s=10.0)
    travel = terms(later, **STEADY).v_r * 0.15
    assert travel == pytest.approx(0.02 * 1.0 + (0.158 - 0.02) * 0.5, rel=1e-3)


def test_s_covers_another_sphere_coming_nearer_faster():
    # The closest sphere (the base) still, an arm sphere 4 mm further swinging in at 0.6 m/s.
    monitor = SafetyMonitor(MonitorConfig(mode="constant", **STEADY))
    alone = monitor.decide(_closest(distance=0.9), ROBOT, 10.0).terms
    swinging = replace(_closest(distance=0.9), sphere_gaps=np.array([0.0, 0.004]),
                       sphere_approach=np.array([0.0, 0.6]))  # fmt: skip
    terms = SafetyMonitor(MonitorConfig(mode="constant", **STEADY)).decide(swinging, ROBOT, 10.0)
    assert terms.terms.v_r * terms.terms.t_r == pytest.approx(0.6 * 0.158 - 0.004, rel=1e-3)
    assert terms.terms.s > alone.s + 0.09


@pytest.mark.parametrize("robot_k", [math.nan, -0.1, 1.5])
def test_a_robot_k_out_of_range_stops_the_robot(robot_k):
    decision = SafetyMonitor().decide(_closest(robot_k=robot_k), ROBOT, 10.0)
    assert decision.k == 0.0 and "k must lie in [0, 1]" in decision.reason


@pytest.mark.parametrize("sigma", [1.6, 0.78, math.inf, math.nan])
def test_a_new_track_takes_the_iso_speed_not_a_speed_of_0(sigma):
    # A track that has just (re)started says v = 0 with its initial 1.6 m/s uncertainty: a
    # hand 0.9 m away may be coming at 2 m/s, so S is the ISO form's, not its floor.
    new = SafetyMonitor().decide(_closest(distance=0.9, velocity_sigma=sigma), ROBOT, 10.0)
    iso = SafetyMonitor(MonitorConfig(mode="constant")).decide(_closest(distance=0.9), ROBOT, 10.0)
    assert new.mode == "fis" and new.terms.s == pytest.approx(iso.terms.s)
    assert new.terms.v_h == pytest.approx(1.6) and new.terms.alpha == 1.0 and new.k == 0.0
    assert "human speed not yet tracked" in new.reason
    steady = SafetyMonitor(MonitorConfig(**STEADY))
    tracked = steady.decide(_closest(distance=0.9, velocity_sigma=0.54), ROBOT, 10.0)
    assert tracked.terms.s < 0.5 and tracked.k == 1.0 and "tracked" not in tracked.reason


def test_a_restarted_track_is_trusted_once_its_speed_is_near_the_truth():
    """A hand coming at a steady 2 m/s, its track restarted: at the first update the
    estimate is still pulled towards the new track's 0 (1.58 m/s), and is not trusted."""
    limit = MonitorConfig().max_velocity_sigma
    tracker = ClosestPointTracker()
    for i in range(4):
        tracked = tracker.update(np.array([1.0 - 2.0 * i / 30, 0.0, 1.0]), i / 30, cluster_id=4)
        speed = -float(tracked.velocity[0])
        if velocity_sigma(tracked.covariance) <= limit:
            assert i >= 2 and speed > 0.95 * 2.0, (i, speed)


def test_velocity_sigma_of_a_new_and_of_an_updated_track():
    tracker = ClosestPointTracker()
    started = tracker.update(np.array([1.0, 0.0, 1.0]), 0.0, cluster_id=4)
    assert velocity_sigma(started.covariance) == pytest.approx(1.6)
    updated = tracker.update(np.array([0.95, 0.0, 1.0]), 1 / 30, cluster_id=4)
    assert 0.1 < velocity_sigma(updated.covariance) < 1.0
    assert math.isnan(velocity_sigma(np.full((6, 6), np.nan)))


def test_fis_mode_slows_more_for_a_fast_approach_and_for_skin():
    monitor = SafetyMonitor()
    still = monitor.decide(_closest(distance=0.9), ROBOT, 10.0)
    approaching = monitor.decide(_closest(distance=0.9, v_h=(-1.0, 0, 0)), ROBOT, 10.0)
    assert approaching.terms.v_h == pytest.approx(1.0) and approaching.d_dot == pytest.approx(-1)
    assert approaching.terms.s > still.terms.s and approaching.k < still.k
    cold = monitor.decide(_closest(distance=0.9, v_h=(-0.5, 0, 0), v_r=(0.3, 0, 0),
                                   temperature=24.0), ROBOT, 10.0)  # fmt: skip
    warm = monitor.decide(_closest(distance=0.9, v_h=(-0.5, 0, 0), v_r=(0.3, 0, 0),
                                   temperature=35.0), ROBOT, 10.0)  # fmt: skip
    assert cold.terms.alpha <= warm.terms.alpha and cold.k >= warm.k
    unknown = monitor.decide(_closest(distance=0.9, v_h=(-0.5, 0, 0), v_r=(0.3, 0, 0),
                                      temperature=None), ROBOT, 10.0)  # fmt: skip
    assert unknown.terms.alpha >= warm.terms.alpha, "no reading counts as skin"


def test_the_override_never_exceeds_what_the_inputs_allow():
    """k is 0 inside S whatever the mode, and S holds the robot's own braking distance."""
    rng = np.random.default_rng(3)
    for mode in ("fis", "constant"):
        for _ in range(300):
            monitor = SafetyMonitor(MonitorConfig(mode=mode))  # independent instants
            closest = _closest(
                distance=rng.uniform(0, 3), v_h=rng.uniform(-2, 2, 3),
                v_r=rng.uniform(-1.5, 1.5, 3), temperature=rng.uniform(20, 40),
            )  # fmt: skip
            decision = monitor.decide(closest, _robot(10.0, rng.uniform(0.1, 0.6)), 10.0)
            terms = decision.terms
            assert 0.0 <= decision.k <= 1.0
            if decision.distance_m <= terms.s:
                assert decision.k == 0.0
            # B holds the braking from the measured approach speed at least.
            v_r = float(closest.robot_velocity @ closest.human_point) / closest.distance_m
            assert terms.b >= v_r * terms.t_s / 2 - 1e-12
            assert terms.v_r * terms.t_r >= v_r * (terms.t_r + 0.008) - 1e-12
            assert terms.t_s >= 0.3


def test_measured_latency_raises_the_reaction_time_never_lowers_it():
    params = SeparationParameters(t_r=0.1)
    monitor = SafetyMonitor(MonitorConfig(separation=params, measured_latency=True))
    assert monitor.reaction_time_s() == 0.1
    for latency in np.linspace(0.02, 0.05, 50):
        monitor.record_reaction_time(latency)
    assert monitor.reaction_time_s() == 0.1, "a faster measured loop never shrinks T_R"
    for latency in np.full(50, 0.2):
        monitor.record_reaction_time(latency)
    assert monitor.reaction_time_s() == pytest.approx(0.2)
    decision = monitor.decide(_closest(distance=1.0, v_h=(-1.0, 0, 0)), ROBOT, 10.0)
    assert decision.terms.t_r == pytest.approx(0.2)
    unmeasured = SafetyMonitor(MonitorConfig(separation=params))
    unmeasured.record_reaction_time(0.5)
    assert unmeasured.reaction_time_s() == 0.1


def test_a_predicted_reach_into_the_robots_path_slows_it_before_the_hand_arrives():
    monitor = SafetyMonitor(MonitorConfig(**STEADY))
    # The robot about to place into box 1 (0.45, 0.0): its spheres over the box's opening.
    over_box = np.array([[0.45, 0.0, 0.38, 0.05], [0.3, 0.0, 0.6, 0.08]])
    robot = _robot(10.0, 0.3, spheres_ahead=over_box)
    closest = _closest(distance=1.2)  # the worker's hand still far: full speed on its own
    alone = monitor.decide(closest, robot, 10.0)
    assert alone.k == 1.0
    assert monitor.decide(closest, robot, 10.0, None) == alone, "no prediction: unchanged"
    reach = ReachPrediction(capture_s=9.98, region=1)
    slowed = monitor.decide(closest, robot, 10.0, reach)
    assert slowed.k == 0.0 and slowed.reason.startswith("predicted reach into region 1")
    above = _robot(10.0, 0.3, spheres_ahead=np.array([[0.45, 0.0, 0.98, 0.05]]))
    nearing = monitor.decide(closest, above, 10.0, reach)  # 0.6 m over the region: slower
    assert 0.0 < nearing.k < 1.0 and "0.60 m" in nearing.reason
    assert monitor.decide(closest, robot, 10.0, ReachPrediction(9.98, 5)).k < 1.0
    away = _robot(10.0, 0.3, spheres_ahead=np.array([[0.1, -0.6, 0.5, 0.05]]))
    assert monitor.decide(closest, away, 10.0, ReachPrediction(9.98, 5)) == alone
    for ignored in (ReachPrediction(9.98, -1), ReachPrediction(9.5, 1)):  # none; stale
        assert monitor.decide(closest, robot, 10.0, ignored) == alone
    no_path = _robot(10.0, 0.3)  # a prediction it cannot judge: invalid input
    unjudged = monitor.decide(closest, no_path, 10.0, reach)
    assert unjudged.k == 0.0 and unjudged.mode == "fail_safe"


def test_a_predicted_region_is_where_the_prediction_says_not_the_default_cells_box():
    monitor = SafetyMonitor()
    over_box_1 = _robot(10.0, 0.3, spheres_ahead=np.array([[0.45, 0.0, 0.38, 0.05]]))
    closest = _closest(distance=1.2)
    alone = monitor.decide(closest, over_box_1, 10.0)
    # Label 1 of a model trained in another cell: a target 1 m from the robot's path.
    elsewhere = (np.array([0.4, 1.1, 0.0]), np.array([0.5, 1.2, 0.3]))
    far = monitor.decide(closest, over_box_1, 10.0, ReachPrediction(9.98, 1, elsewhere))
    assert far == alone
    under = (np.array([0.4, -0.05, 0.0]), np.array([0.5, 0.05, 0.35]))
    near = monitor.decide(closest, over_box_1, 10.0, ReachPrediction(9.98, 7, under))
    assert near.k == 0.0 and near.reason.startswith("predicted reach into region 7")
    # A region of no known volume (a model of another cell sent without its boxes).
    unknown = monitor.decide(closest, over_box_1, 10.0, ReachPrediction(9.98, 7))
    assert unknown.k == 0.0 and "region 7 has no volume" in unknown.reason
    # A volume with no extent (a corrupt message) is no region a hand reaches into.
    point = (np.array([2.0, 2.0, 0.0]), np.array([2.0, 2.0, 0.0]))
    corrupt = monitor.decide(closest, over_box_1, 10.0, ReachPrediction(9.98, 1, point))
    assert corrupt.k == 0.0 and "region 1's volume has no extent" in corrupt.reason


def test_a_predicted_reach_counts_when_perception_has_just_lost_the_person():
    monitor = SafetyMonitor()
    robot = _robot(10.0, 0.3, spheres_ahead=np.array([[0.45, 0.0, 0.38, 0.05]]))
    seen = monitor.decide(_closest(distance=1.2, capture_s=9.9), robot, 10.0)
    assert seen.k == 1.0
    nobody = ClosestMeasurement(capture_s=9.98, present=False)
    assert monitor.decide(nobody, robot, 10.0).k == 1.0, "no prediction: full speed"
    # The reach predicted of the person seen 80 ms ago, into the robot's path: S is theirs.
    reached = monitor.decide(nobody, robot, 10.0, ReachPrediction(9.95, 1))
    assert reached.k == 0.0 and reached.reason.startswith("predicted reach into region 1")
    assert reached.terms == seen.terms
    # Far from the robot's path, the prediction changes nothing.
    away = _robot(10.0, 0.3, spheres_ahead=np.array([[0.1, -1.6, 0.5, 0.05]]))
    assert monitor.decide(nobody, away, 10.0, ReachPrediction(9.95, 1)).k == 1.0


def test_a_predicted_reach_with_nobody_seen_lately_stops_the_robot():
    monitor = SafetyMonitor()
    robot = _robot(10.0, 0.3, spheres_ahead=np.array([[0.1, -1.6, 0.5, 0.05]]))
    nobody = ClosestMeasurement(capture_s=9.98, present=False)
    decision = monitor.decide(nobody, robot, 10.0, ReachPrediction(9.95, 1))
    assert decision.k == 0.0 and "nobody in view to judge it by" in decision.reason


def test_a_prediction_from_the_future_stops_the_robot():
    monitor = SafetyMonitor()
    robot = _robot(10.0, 0.3, spheres_ahead=np.array([[0.1, -1.6, 0.5, 0.05]]))
    decision = monitor.decide(_closest(distance=1.2), robot, 10.0, ReachPrediction(10.2, 1))
    assert decision.k == 0.0 and decision.mode == "fail_safe"
    assert "region prediction stamped 0.200 s in the future" in decision.reason


def test_a_bad_prediction_with_nobody_in_view_stops_for_that_decision_only():
    monitor = SafetyMonitor()
    robot = _robot(10.0, 0.3, spheres_ahead=np.array([[0.1, -1.6, 0.5, 0.05]]))
    # Sensor fusion sends a distance of 0 when nobody is there: no sighting to hold on.
    nobody = ClosestMeasurement(capture_s=9.98, present=False, distance_m=0.0)
    assert monitor.decide(nobody, robot, 10.0, ReachPrediction(10.2, 1)).k == 0.0
    later = ClosestMeasurement(capture_s=10.01, present=False, distance_m=0.0)
    assert monitor.decide(later, replace(robot, stamp_s=10.03), 10.03).k == 1.0
    assert monitor.decide(nobody, robot, 10.0, ReachPrediction(math.nan, 1)).k == 0.0


def test_a_reach_seen_by_replicas_is_judged_by_the_largest_s_of_their_last_capture():
    monitor = SafetyMonitor()
    robot = _robot(10.0, 0.3, spheres_ahead=np.array([[0.45, 0.0, 0.98, 0.05]]))
    # Both far enough for full speed (no near sighting to hold on), the second one slower.
    fast = _closest(distance=3.0, v_h=(-1.5, 0, 0), capture_s=9.9)
    slow = _closest(distance=3.0, capture_s=9.9)
    (decided, _), alone = monitor.decide_least([fast, slow], robot, 10.0), SafetyMonitor()
    assert decided.k == 1.0
    largest, smaller = (alone.decide(m, robot, 10.0).terms for m in (fast, slow))
    assert largest.s > smaller.s
    nobody = ClosestMeasurement(capture_s=9.98, present=False)
    reached = monitor.decide(nobody, robot, 10.0, ReachPrediction(9.95, 1))
    assert reached.k < 1.0 and reached.terms == largest


def test_a_hold_running_when_the_clock_steps_back_runs_its_time_again_from_there():
    """Lost at 0.6 m, then the wall clock steps back 20 s: the hold neither waits 20 s for
    the clock to catch up nor ends at once; it runs its whole second from the step."""
    monitor = SafetyMonitor(MonitorConfig(lost_person_hold_s=1.0))
    assert monitor.decide(_closest(distance=0.6, capture_s=9.98), ROBOT, 10.0).k < 1.0
    assert _lost_frames(monitor, 10.0, 6) == [0.0] * 6
    ks = _lost_frames(monitor, 10.2 - 20.0, 40)
    assert ks[:31] == [0.0] * 31 and ks[31:] == [1.0] * 9
    assert monitor.clock_steps_back == 1


def test_a_predicted_reach_after_the_clock_steps_back_is_judged_by_no_older_s():
    monitor = SafetyMonitor()
    robot = _robot(10.0, 0.3, spheres_ahead=np.array([[0.45, 0.0, 0.38, 0.05]]))
    box = (np.array([0.4, -0.05, 0.0]), np.array([0.5, 0.05, 0.35]))
    standing = monitor.decide(_closest(distance=1.5, capture_s=9.98), robot, 10.0)
    # 60 s back: someone coming fast, then nobody, with a reach predicted into the path.
    back = _robot(-50.0, 0.3, spheres_ahead=robot.spheres_ahead)
    coming = _closest(distance=2.5, v_h=(-1.0, 0.0, 0.0), capture_s=-50.02)
    seen = monitor.decide(coming, back, -50.0)
    assert seen.k == 1.0 and seen.terms.s > standing.terms.s
    hidden = monitor.decide(ClosestMeasurement(-49.99, present=False), back, -49.98,
                            ReachPrediction(-49.99, 1, box))  # fmt: skip
    assert hidden.predicted_reach and hidden.terms.s == seen.terms.s
