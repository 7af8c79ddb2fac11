"""ISO/TS 15066 separation distance, approach speeds and the speed override k(d)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.safety_fis.separation import (
    RobotLimits,
    SeparationParameters,
    SeparationTerms,
    approach_speeds,
    constant_separation,
    protective_separation,
    robot_travel,
    speed_override,
    speed_override_array,
)

PARAMS = SeparationParameters()  # T_R 0.15, T_S 0.30, B 0.075, C 0.208, Z_S 0.10, Z_R 0.02
STATIC = 0.075 + 0.208 + 0.10 + 0.02  # B + C + Z_S + Z_R = 0.403 m
NU = 2.0


# ============================================================================ approach speeds
ORIGIN = np.zeros(3)
ONE_X = np.array([1.0, 0.0, 0.0])


def test_approaching_points_give_positive_speeds():
    v_h, v_r = approach_speeds(ORIGIN, [0.5, 0.0, 0.0], ONE_X, [-0.3, 0.0, 0.0])
    assert v_h == pytest.approx(0.5)
    assert v_r == pytest.approx(0.3)


def test_receding_points_give_negative_speeds():
    v_h, v_r = approach_speeds(ORIGIN, [-0.5, 0.0, 0.0], ONE_X, [0.3, 0.0, 0.0])
    assert v_h == pytest.approx(-0.5)
    assert v_r == pytest.approx(-0.3)


def test_motion_perpendicular_to_the_line_gives_zero():
    v_h, v_r = approach_speeds(ORIGIN, [0.0, 1.2, 0.0], ONE_X, [0.0, 0.0, 2.0])
    assert v_h == pytest.approx(0.0, abs=1e-15)
    assert v_r == pytest.approx(0.0, abs=1e-15)


def test_oblique_motion_is_projected_on_the_line():
    p_h = np.array([0.2, -0.4, 1.0])
    line = np.array([0.0, 0.6, 0.8])  # unit, points from the human to the robot
    p_r = p_h + 0.7 * line
    # 1 m/s at 60 degrees from the line, in the plane of the line and x.
    velocity = math.cos(math.pi / 3) * line + math.sin(math.pi / 3) * np.array([1.0, 0, 0])
    v_h, v_r = approach_speeds(p_h, velocity, p_r, velocity)
    assert v_h == pytest.approx(0.5)
    # The robot point moves the same way: it runs away from the human as fast.
    assert v_r == pytest.approx(-0.5)


def test_coincident_points_give_the_worst_case_speed_magnitudes():
    point = np.array([0.3, 0.1, 0.9])
    v_h, v_r = approach_speeds(point, [0.0, -0.3, 0.4], point, [1.0, 2.0, 2.0])
    assert v_h == pytest.approx(0.5)
    assert v_r == pytest.approx(3.0)


@pytest.mark.parametrize("which", range(4))
@pytest.mark.parametrize("bad", [[math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0]])
def test_approach_speeds_reject_bad_vectors(which: int, bad: list[float]):
    arguments = [ORIGIN, ORIGIN, ONE_X, ORIGIN]
    arguments[which] = np.array(bad)
    with pytest.raises(ValueError):
        approach_speeds(*arguments)


# ================================================================================ parameters
def test_default_parameters_are_the_design_values():
    assert (PARAMS.t_r, PARAMS.t_s, PARAMS.b, PARAMS.c, PARAMS.z_s, PARAMS.z_r) == (
        0.15,
        0.30,
        0.075,
        0.208,
        0.10,
        0.02,
    )
    assert (PARAMS.nu, PARAMS.human_speed, PARAMS.human_speed_near) == (2.0, 1.6, 2.0)
    assert PARAMS.near_distance == 0.5
    assert PARAMS.static_margin == pytest.approx(STATIC)


@pytest.mark.parametrize(
    "change",
    [
        {"t_r": -0.01},
        {"t_s": math.nan},
        {"b": -1.0},
        {"c": math.inf},
        {"z_s": -0.1},
        {"z_r": -1e-9},
        {"nu": 1.0},
        {"nu": 0.5},
        {"nu": math.inf},
        {"human_speed": -1.6},
        {"human_speed_near": 1.5},  # slower near the robot than far from it
        {"near_distance": -0.5},
    ],
)
def test_invalid_parameters_are_refused(change: dict[str, float]):
    with pytest.raises(ValueError):
        SeparationParameters(**change)


def test_parameters_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PARAMS.t_r = 0.0  # type: ignore[misc]


# ======================================================================== protective distance
def test_iso_ts_15066_hand_example():
    # v_H (T_R + T_S) + v_R T_R + B + C + Z_S + Z_R = 1.6*0.45 + 0.5*0.15 + 0.403
    expected = 1.6 * (0.15 + 0.30) + 0.5 * 0.15 + (0.075 + 0.208 + 0.10 + 0.02)
    assert expected == pytest.approx(1.198)
    terms = protective_separation(1.6, 0.5, 1.0, PARAMS)
    assert terms.s == pytest.approx(expected, abs=1e-12)
    assert terms.s == pytest.approx(1.20, abs=0.005)
    assert terms.warning == pytest.approx(2.0 * expected, abs=1e-12)
    assert terms == SeparationTerms(
        v_h=1.6,
        v_r=0.5,
        t_r=0.15,
        t_s=0.30,
        b=0.075,
        c=0.208,
        z_s=0.10,
        z_r=0.02,
        alpha=1.0,
        s=terms.s,
        warning=terms.warning,
    )


def test_terms_add_up_to_s():
    terms = protective_separation(1.1, 0.8, 0.7, PARAMS)
    velocity = terms.v_h * (terms.t_r + terms.t_s) + terms.v_r * terms.t_r
    static = terms.b + terms.c + terms.z_s + terms.z_r
    assert terms.s == pytest.approx(terms.alpha * velocity + static, abs=1e-12)


def test_alpha_scales_only_the_velocity_terms():
    velocity = 1.6 * 0.45 + 0.5 * 0.15
    assert protective_separation(1.6, 0.5, 0.0, PARAMS).s == pytest.approx(STATIC)
    assert protective_separation(1.6, 0.5, 0.5, PARAMS).s == pytest.approx(STATIC + velocity / 2)


def test_receding_speeds_never_shrink_s_below_the_static_margin():
    receding = protective_separation(-1.5, -0.7, 1.0, PARAMS)
    assert receding.s == pytest.approx(STATIC)
    assert (receding.v_h, receding.v_r) == (0.0, 0.0)
    # Only the receding party is dropped: the other still counts in full.
    assert protective_separation(-1.5, 0.5, 1.0, PARAMS).s == pytest.approx(STATIC + 0.075)
    assert protective_separation(1.0, -0.5, 1.0, PARAMS).s == pytest.approx(STATIC + 0.45)


@pytest.mark.parametrize(
    ("v_h", "v_r", "alpha"),
    [
        (math.nan, 0.0, 1.0),
        (0.0, math.inf, 1.0),
        (0.0, 0.0, math.nan),
        (0.0, 0.0, 1.01),
        (0.0, 0.0, -0.01),
    ],
)
def test_protective_separation_rejects_bad_input(v_h: float, v_r: float, alpha: float):
    with pytest.raises(ValueError):
        protective_separation(v_h, v_r, alpha, PARAMS)


# ========================================================================== constant ISO form
def test_constant_form_uses_1_6_m_s_from_0_5_m():
    for distance in (0.5, 0.8, 3.0):
        terms = constant_separation(distance, 0.5, PARAMS)
        assert (terms.v_h, terms.alpha) == (1.6, 1.0)
        assert terms.s == pytest.approx(1.198)


def test_constant_form_switches_to_2_0_m_s_under_0_5_m():
    for distance in (0.0, 0.2, np.nextafter(0.5, 0.0)):
        terms = constant_separation(distance, 0.5, PARAMS)
        assert (terms.v_h, terms.alpha) == (2.0, 1.0)
        assert terms.s == pytest.approx(2.0 * 0.45 + 0.5 * 0.15 + STATIC)


# A fast cell: S at 1.6 m/s is 0.36 m, under 0.5 m, where ISO 13855 keeps 2.0 m/s.
FAST_CELL = SeparationParameters(t_r=0.05, t_s=0.05, b=0.05, c=0.1, z_s=0.04, z_r=0.01)


def test_constant_form_keeps_2_0_m_s_when_s_at_1_6_m_s_would_be_under_0_5_m():
    far = constant_separation(2.0, 0.0, FAST_CELL)
    assert far.v_h == 2.0
    assert far.s == pytest.approx(2.0 * 0.1 + 0.2)


def test_constant_form_gives_k_without_a_jump_at_0_5_m():
    def k_at(distance: float) -> float:
        terms = constant_separation(distance, 0.0, FAST_CELL)
        return speed_override(distance, terms.s, FAST_CELL.nu)

    below, above = k_at(np.nextafter(0.5, 0.0)), k_at(0.5)
    assert above > 0.0  # inside the blend band: a jump would show
    assert above - below == pytest.approx(0.0, abs=1e-9)


def iso_13855_distance(v_r: float, params: SeparationParameters) -> float:
    """ISO 13855's rule on S: 2.0 m/s if that gives at most 0.5 m, else 1.6 m/s, min 0.5 m."""
    fast = protective_separation(params.human_speed_near, v_r, 1.0, params).s
    if fast <= params.near_distance:
        return fast
    slow = protective_separation(params.human_speed, v_r, 1.0, params).s
    return max(slow, params.near_distance)


@settings(max_examples=300, deadline=None)
@given(
    times=st.tuples(*[st.floats(0.0, 0.5)] * 2),
    margins=st.tuples(*[st.floats(0.0, 0.3)] * 4),
    v_r=st.floats(0.0, 2.0),
    distance=st.floats(0.5, 5.0),
)
def test_constant_form_is_never_below_iso_13855(times, margins, v_r, distance):
    params = SeparationParameters(*times, *margins)
    terms = constant_separation(distance, v_r, params)
    assert terms.s >= iso_13855_distance(v_r, params) - 1e-12


@pytest.mark.parametrize("distance", [math.nan, -0.01, math.inf])
def test_constant_form_rejects_bad_distances(distance: float):
    with pytest.raises(ValueError):
        constant_separation(distance, 0.5, PARAMS)


# ============================================================================ speed override
S = 1.198
H = 1e-4  # finite-difference step, m


def k(distance: float) -> float:
    return speed_override(distance, S, NU)


def test_k_is_zero_up_to_s_and_one_from_nu_s():
    assert [k(d) for d in (0.0, 0.5, S)] == [0.0, 0.0, 0.0]
    assert [k(d) for d in (NU * S, 3.0, 100.0)] == [1.0, 1.0, 1.0]
    assert 0.0 < k(S + 0.01) < k(1.5 * S) < k(NU * S - 0.01) < 1.0


def test_k_between_is_the_quintic_smoothstep():
    for x in (0.1, 0.25, 0.5, 0.8, 0.95):
        expected = 10 * x**3 - 15 * x**4 + 6 * x**5
        assert k(S + x * (NU - 1) * S) == pytest.approx(expected, abs=1e-12)
    assert k(1.5 * S) == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize(("edge", "value"), [(S, 0.0), (NU * S, 1.0)])
def test_k_is_continuous_at_both_ends(edge: float, value: float):
    assert k(edge - H) == pytest.approx(value, abs=1e-9)
    assert k(edge + H) == pytest.approx(value, abs=1e-9)


@pytest.mark.parametrize("edge", [S, NU * S])
def test_first_derivative_of_k_vanishes_at_both_ends(edge: float):
    left = (k(edge) - k(edge - H)) / H
    right = (k(edge + H) - k(edge)) / H
    assert left == pytest.approx(0.0, abs=1e-5)
    assert right == pytest.approx(0.0, abs=1e-5)
    # A linear blend would have slope 1 / ((nu - 1) S), about 0.83 per metre here.


@pytest.mark.parametrize("edge", [S, NU * S])
def test_second_derivative_of_k_vanishes_at_both_ends(edge: float):
    central = (k(edge + H) - 2 * k(edge) + k(edge - H)) / H**2
    inside = edge + 2 * H if edge == S else edge - 2 * H
    one_sided = (k(inside + H) - 2 * k(inside) + k(inside - H)) / H**2
    # The quintic's curvature is 60 x / w^2 near x = 0: about 0.007 per m^2 at 2H in. A cubic
    # smoothstep 3x^2 - 2x^3 would be near 6 / w^2, about 4 per m^2.
    assert central == pytest.approx(0.0, abs=0.02)
    assert one_sided == pytest.approx(0.0, abs=0.02)


def test_k_rises_strictly_inside_the_band():
    band = np.linspace(S, NU * S, 2001)
    values = speed_override_array(band, S, NU)
    assert (np.diff(values[1:-1]) > 0.0).all()
    assert values[0] == 0.0
    assert values[-1] == 1.0


def test_vectorised_k_matches_the_scalar_one_and_broadcasts():
    distances = np.linspace(0.0, 3.0, 301)
    expected = np.array([k(d) for d in distances])
    np.testing.assert_array_equal(speed_override_array(distances, S, NU), expected)
    separations = np.array([[0.5], [1.0], [1.5]])
    grid = speed_override_array(distances, separations, NU)
    assert grid.shape == (3, 301)
    assert grid[1, 150] == speed_override(1.5, 1.0, NU)


def test_zero_separation_steps_from_zero_to_one():
    assert speed_override(0.0, 0.0, NU) == 0.0
    assert speed_override(1e-6, 0.0, NU) == 1.0


@pytest.mark.parametrize(
    ("distance", "separation", "nu"),
    [
        (math.nan, S, NU),
        (-0.01, S, NU),
        (math.inf, S, NU),
        (1.0, math.nan, NU),
        (1.0, -0.1, NU),
        (1.0, math.inf, NU),
        (1.0, S, 1.0),
        (1.0, S, math.nan),
    ],
)
def test_speed_override_rejects_bad_input(distance: float, separation: float, nu: float):
    with pytest.raises(ValueError):
        speed_override(distance, separation, nu)
    with pytest.raises(ValueError):
        speed_override_array([2.0, distance], separation, nu)


@settings(max_examples=500, deadline=None)
@given(
    d1=st.floats(0.0, 20.0),
    d2=st.floats(0.0, 20.0),
    separation=st.floats(0.0, 5.0),
    nu=st.floats(1.0, 10.0, exclude_min=True),
)
def test_k_is_in_unit_interval_and_non_decreasing_in_distance(d1, d2, separation, nu):
    near, far = sorted((d1, d2))
    k_near = speed_override(near, separation, nu)
    k_far = speed_override(far, separation, nu)
    assert 0.0 <= k_near <= k_far <= 1.0


@settings(max_examples=200, deadline=None)
@given(
    v_h=st.floats(-3.0, 3.0),
    v_r=st.floats(-3.0, 3.0),
    alpha_low=st.floats(0.0, 1.0),
    alpha_high=st.floats(0.0, 1.0),
)
def test_s_is_at_least_the_static_margin_and_grows_with_alpha(v_h, v_r, alpha_low, alpha_high):
    alpha_low, alpha_high = sorted((alpha_low, alpha_high))
    low = protective_separation(v_h, v_r, alpha_low, PARAMS)
    high = protective_separation(v_h, v_r, alpha_high, PARAMS)
    assert PARAMS.static_margin <= low.s <= high.s
    assert high.warning == pytest.approx(NU * high.s)


LIMITS = RobotLimits(max_speed=1.0, max_acceleration=4.0, rise_rate_per_s=2.0, stop_time_s=0.3)


def _simulated_travel(k0, g0, acceleration, speed_up, window_s, limits, lead_s=0.0):
    """A robot at k0 on a path of nominal speed g0 (per unit of k) at a state `lead_s` after
    the capture: k rising at `speed_up` times the rate to 1, the path's speed changing at
    `acceleration`, then a stop at 1 / T_S. Its travel over the window and over the stop."""
    dt = 1e-5
    t = np.arange(0.0, window_s - lead_s, dt)
    k = np.minimum(1.0, k0 + speed_up * limits.rise_rate_per_s * t)
    s = np.concatenate([[0.0], np.cumsum(k[:-1]) * dt])
    g = np.clip(g0 + acceleration * s, -limits.max_speed, limits.max_speed)
    reaction = float(np.sum(k * g) * dt)
    k_end, s_end = float(k[-1]), float(s[-1])
    stop = np.arange(0.0, k_end * limits.stop_time_s, dt)
    k_stop = k_end - stop / limits.stop_time_s
    s_stop = s_end + np.concatenate([[0.0], np.cumsum(k_stop[:-1]) * dt])
    g_stop = np.clip(g0 + acceleration * s_stop, -limits.max_speed, limits.max_speed)
    return reaction, float(np.sum(k_stop * g_stop) * dt)


@settings(max_examples=150, deadline=None)
@given(
    k0=st.floats(0.0, 1.0),
    g0=st.floats(-1.0, 1.0),
    acceleration=st.floats(-4.0, 4.0),
    speed_up=st.floats(0.0, 1.0),
    window_s=st.floats(0.02, 0.4),
)
def test_robot_travel_bounds_a_simulated_robot(k0, g0, acceleration, speed_up, window_s):
    reaction, braking = _simulated_travel(k0, g0, acceleration, speed_up, window_s, LIMITS)
    bound = robot_travel(k0 * g0, k0, 0.0, window_s, LIMITS)
    assert bound.reaction >= reaction - 1e-4
    assert bound.braking >= braking - 1e-4


def test_robot_travel_is_the_measured_speed_on_a_steady_path_at_full_speed():
    steady = RobotLimits(1.0, 1e-12, 2.0, 0.3)
    travel = robot_travel(0.5, 1.0, 0.0, 0.15, steady)
    assert travel.reaction == pytest.approx(0.5 * 0.15) and travel.braking == pytest.approx(0.075)
    # The worst case is reached: k rising at its rate, the path at its top acceleration.
    reaction, braking = _simulated_travel(0.5, 0.4, 4.0, 1.0, 0.158, LIMITS)
    bound = robot_travel(0.2, 0.5, 0.0, 0.158, LIMITS)
    assert bound.reaction == pytest.approx(reaction, rel=0.05)
    assert bound.braking == pytest.approx(braking, rel=0.05)


def test_robot_travel_from_states_before_and_after_the_capture():
    steady = RobotLimits(1.0, 1e-12, 2.0, 0.3)
    # 30 ms before: the robot rises for 30 ms more before the window ends.
    before = robot_travel(0.0, 0.0, -0.03, 0.15, steady)
    assert before.reaction == pytest.approx(_simulated_travel(0, 1, 0, 1, 0.15, steady, -0.03)[0],
                                            rel=0.05)  # fmt: skip
    assert before.reaction > robot_travel(0.0, 0.0, 0.0, 0.15, steady).reaction
    # 30 ms after: until the state, the robot may have been at top speed.
    after = robot_travel(0.0, 0.0, 0.03, 0.15, steady)
    assert after.reaction >= 0.03 * 1.0
    # A state from after the window: top speed throughout.
    assert robot_travel(0.0, 0.0, 0.2, 0.15, steady) == (0.15, 0.15)


def test_robot_travel_when_k_says_less_than_the_speed():
    # Unknown k, or a speed above what k allows (k or the limit is wrong): the robot may be
    # at full speed, as fast as measured if that is above its limit.
    assert robot_travel(0.3, None, 0.0, 0.15, LIMITS) == pytest.approx((0.15, 0.15))
    assert robot_travel(0.8, 0.5, 0.0, 0.15, LIMITS) == pytest.approx((0.15, 0.15))
    assert robot_travel(1.4, 1.0, 0.0, 0.15, LIMITS) == pytest.approx((0.21, 0.21))
    # Any k at once (no rise rate known): full speed from the start.
    at_once = RobotLimits(1.0, 1e-12, math.inf, 0.3)
    assert robot_travel(0.0, 0.0, 0.0, 0.15, at_once) == pytest.approx((0.15, 0.15))


@pytest.mark.parametrize(
    "arguments",
    [(math.nan, 1.0, 0.0, 0.15), (0.0, -0.1, 0.0, 0.15), (0.0, math.nan, 0.0, 0.15),
     (0.0, 1.0, math.inf, 0.15), (0.0, 1.0, 0.0, -0.1)],
)  # fmt: skip
def test_robot_travel_rejects_invalid_input(arguments):
    with pytest.raises(ValueError):
        robot_travel(*arguments, LIMITS)


@pytest.mark.parametrize(
    "field", ["max_speed", "max_acceleration", "rise_rate_per_s", "stop_time_s"]
)
def test_robot_limits_must_be_positive(field):
    with pytest.raises(ValueError):
        dataclasses.replace(LIMITS, **{field: 0.0})


@pytest.mark.parametrize("k0", [0.0, 0.3, 0.9])
def test_robot_travel_bounds_the_governors_steps(k0):
    # The bridge's governor raises k once a period and the robot moves at it for the
    # whole period: a period ahead of a continuous rise.
    from services.robot_bridge.speed_governor import SpeedGovernor

    period, window = 0.008, 0.16  # T_R 0.152 s and a period: 20 periods
    limits = RobotLimits(1.0, 1e-12, 2.0, 0.3, control_period_s=period)
    governor = SpeedGovernor(0.3, 2.0, initial_k=k0)
    ks = [governor.step(1.0, 1.0, period) for _ in range(round(window / period))]
    travel = sum(k * 1.0 * period for k in ks)  # a path at 1 m/s per unit of k
    bound = robot_travel(k0 * 1.0, k0, 0.0, window, limits)
    assert bound.reaction >= travel - 1e-12
    assert bound.reaction <= travel + 0.01


def test_robot_travel_takes_the_sphere_that_may_come_nearest():
    steady = RobotLimits(1.0, 1e-12, 2.0, 0.3)
    # The closest sphere still, another 1 cm further coming at 0.5 m/s at full speed.
    alone = robot_travel(0.0, 1.0, 0.0, 0.15, steady)
    both = robot_travel([0.0, 0.5], 1.0, 0.0, 0.15, steady, gaps=[0.0, 0.01])
    assert alone.reaction == pytest.approx(0.0) and alone.braking == pytest.approx(0.0)
    assert both.reaction == pytest.approx(0.5 * 0.15 - 0.01)
    assert both.reaction + both.braking == pytest.approx(0.5 * 0.15 + 0.5 * 0.15 - 0.01)
    # One far enough away never counts.
    far = robot_travel([0.1, 0.5], 1.0, 0.0, 0.15, steady, gaps=[0.0, 1.0])
    assert far == robot_travel(0.1, 1.0, 0.0, 0.15, steady)
    with pytest.raises(ValueError):
        robot_travel([0.0, 0.5], 1.0, 0.0, 0.15, steady, gaps=[0.0])
