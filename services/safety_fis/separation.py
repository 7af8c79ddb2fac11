"""ISO/TS 15066 speed and separation monitoring: the protective separation distance and k(d).

Pure numpy: no zenoh, no environment, no clock. The safety FIS service feeds it and publishes
what it returns.

Consumes (SI units, cell frame):

- the closest human-robot pair of a `ClosestPoints` message: the human point and its velocity
  (`tracked_point`, `tracked_velocity` from the Kalman filter) and the robot point and its
  velocity (`robot_point`, `robot_point_velocity`), plus the measured `distance_m`;
- the risk factor alpha in [0, 1] of the fuzzy inference system (1 in the constant mode);
- `SeparationParameters`: T_R, T_S, B, C, Z_S, Z_R, nu and the ISO 13855 constant human speeds.
  T_S and B should match the robot bridge's braking model (`RobotState.stop_time_s`).

Produces:

- `approach_speeds`: v_H and v_R, the closest-point velocities projected on the line between
  the closest points (Costanzo et al., IEEE T-ASE 2020, eqs. 13-14), positive when approaching;
- `robot_travel`: how far the robot point may come towards the human while it still acts on
  older commands and then while it brakes, when k and the path may speed up meanwhile
  (`RobotLimits`): S_R (v_R T_R) and B;
- `SeparationTerms`: every term of S(t) (Costanzo eq. 2) or of the constant ISO/TS 15066 form
  (eq. 1). Its fields map one to one onto `SpeedOverride` (`s` -> `separation_m`, `warning`
  -> `warning_m`, the rest by name), so a published slowdown can be explained;
- `speed_override` / `speed_override_array`: the speed scaling k(d) in [0, 1], 0 up to S, 1 from
  nu*S, a C2 quintic smoothstep between.

Invalid input raises `ValueError`; the service turns that into the fail-safe k = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Closest points nearer than this have no usable line between them. It is far below depth
# sensor resolution (millimetres) and far above float64 round-off at cell scale.
_COINCIDENT_M = 1e-6


# ---------------------------------------------------------------------------------------------
# Approach speeds (Costanzo eqs. 13-14)
# ---------------------------------------------------------------------------------------------


def _vector3(value: ArrayLike, name: str) -> FloatArray:
    """A finite float64 3-vector, or ValueError."""
    vector = np.asarray(value, dtype=np.float64)
    if vector.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {vector.shape}")
    if not np.isfinite(vector).all():
        raise ValueError(f"{name}: not finite: {vector}")
    return vector


def approach_speeds(
    p_h: ArrayLike, v_h_vec: ArrayLike, p_r: ArrayLike, v_r_vec: ArrayLike
) -> tuple[float, float]:
    """Human and robot closest-point speeds along the line between the points, in m/s.

    v_H = v_h_vec . (p_r - p_h) / |p_r - p_h| and v_R = v_r_vec . (p_h - p_r) / |p_h - p_r|:
    each is positive when that point moves towards the other one, negative when it moves away
    and 0 for motion perpendicular to the line.

    Coincident points (closer than 1 micrometre) leave the line undefined; then every
    direction is potentially an approach, so the worst case is returned: the speed magnitudes
    |v_h_vec| and |v_r_vec|.
    """
    p_h, v_h_vec = _vector3(p_h, "p_h"), _vector3(v_h_vec, "v_h_vec")
    p_r, v_r_vec = _vector3(p_r, "p_r"), _vector3(v_r_vec, "v_r_vec")
    human_to_robot = p_r - p_h
    length = float(np.linalg.norm(human_to_robot))
    if length < _COINCIDENT_M:
        return float(np.linalg.norm(v_h_vec)), float(np.linalg.norm(v_r_vec))
    direction = human_to_robot / length
    return float(v_h_vec @ direction), float(-(v_r_vec @ direction))


# ---------------------------------------------------------------------------------------------
# Parameters and terms of S
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotLimits:
    """What bounds the robot's motion between a measurement and its stop (SI units).

    max_speed: the fastest any point of the robot moves at k = 1, m/s.
    max_acceleration: the fastest any point's velocity changes at k = 1, m/s^2 (per second
      of the task's nominal time: at k the path accelerates k^2 times as fast).
    rise_rate_per_s: the most k rises per second (the bridge's governor; inf: at once).
    stop_time_s: a stop from k = 1 takes this long, k falling at 1 / stop_time_s.
    control_period_s: the governor's step: each period's rise holds for the whole period.
    """

    max_speed: float
    max_acceleration: float
    rise_rate_per_s: float
    stop_time_s: float
    control_period_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_acceleration", "stop_time_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not self.rise_rate_per_s > 0.0:
            raise ValueError(f"rise_rate_per_s must be > 0, got {self.rise_rate_per_s}")
        if not (math.isfinite(self.control_period_s) and self.control_period_s >= 0.0):
            raise ValueError(
                f"control_period_s must be finite and >= 0, got {self.control_period_s}"
            )


class RobotTravel(NamedTuple):
    """How far the robot point may come towards the human (m): while the robot still acts on
    older commands (`reaction`, S_R) and then while it brakes (`braking`, B)."""

    reaction: float
    braking: float


# Below this k a measured speed says too little of the path's nominal speed (v / k).
_K_MEASURABLE = 0.05
_SAMPLES = 32


def robot_travel(
    v_r: ArrayLike,
    k: float | None,
    state_lead_s: float,
    window_s: float,
    limits: RobotLimits,
    gaps: ArrayLike | None = None,
) -> RobotTravel:
    """Upper bounds of how far the robot may come towards the human over `window_s` from
    the capture, then over its stop (ISO/TS 15066 integrates v_R over T_R and the stop; the
    speed measured at one instant holds only while neither k nor the path speeds up).

    `v_r` is the approach speed of a robot point, or of several (its link spheres, each
    towards its nearest human point, `gaps` further away than the closest: default 0),
    measured at a robot state whose k is `k` (None: unknown), stamped `state_lead_s` after
    the capture (negative: before). The robot moves at k times its path's nominal speed g:
    g per unit of k is v_r / k, changes by at most `max_acceleration` per second of nominal
    time and never exceeds `max_speed`, while k rises at most at the rise rate, to 1. A
    speed above what k allows (k * `max_speed`) says k or the limit is wrong: then k may be
    1 and the top speed is the one measured. Between the capture and a later state the robot
    may have been faster (braking, or stopped at once by a fault since): there, the top
    speed. Of several points, the one that may come nearest counts: the reaction travel is
    the most any makes up on its gap, and reaction plus braking the most any makes up in all.
    """
    speeds = np.atleast_1d(np.asarray(v_r, dtype=np.float64))
    gaps = np.zeros_like(speeds) if gaps is None else np.asarray(gaps, dtype=np.float64)
    lead = _finite(state_lead_s, "state_lead_s")
    if gaps.shape != speeds.shape or not (np.isfinite(speeds).all() and np.isfinite(gaps).all()):
        raise ValueError("approach speeds and gaps must be finite, one gap per speed")
    if not (math.isfinite(window_s) and window_s >= 0.0):
        raise ValueError(f"window_s must be finite and >= 0, got {window_s}")
    if k is not None and not (math.isfinite(k) and 0.0 <= k <= 1.0):
        raise ValueError(f"k must lie in [0, 1], got {k}")
    reaction, braking = _point_travel(speeds, k, lead, window_s, limits)
    made_up = float(np.max(reaction - gaps, initial=0.0))
    in_all = float(np.max(reaction + braking - gaps, initial=0.0))
    return RobotTravel(made_up, max(in_all - made_up, 0.0))


def _point_travel(
    speeds: FloatArray, k: float | None, lead: float, window_s: float, limits: RobotLimits
) -> tuple[FloatArray, FloatArray]:
    """Each point's reaction and braking travel bound (see `robot_travel`)."""
    top = np.maximum(limits.max_speed, speeds)  # measured faster than its limit: as measured
    known = 0.0 if k is None else k
    unknown = (k is None) | (speeds > known * limits.max_speed)  # or slower than it goes
    per_k = speeds / known if known >= _K_MEASURABLE else top
    g0 = np.where(unknown | (known < _K_MEASURABLE), top, np.maximum(per_k, -top))
    if lead >= window_s:  # a state from after the window says nothing of it
        return top * window_s, top * limits.stop_time_s / 2.0
    unseen = max(lead, 0.0)  # capture to a later state
    start, end = max(-lead, 0.0), window_s - lead  # the rest, from the state on
    taus = np.linspace(start, end, _SAMPLES + 1)
    k_known, progress_known = _k_bound(known, limits.rise_rate_per_s, limits.control_period_s,
                                       taus)  # fmt: skip
    k_hi = np.where(unknown[:, None], 1.0, k_known)
    progress = np.where(unknown[:, None], taus, progress_known)
    along = k_hi * np.clip(g0[:, None] + limits.max_acceleration * progress, 0.0, top[:, None])
    # Both factors only grow with tau: the right sums bound the integral from above.
    reaction = top * unseen + along[:, 1:].sum(axis=1) * (end - start) / _SAMPLES
    k_end, progress_end = k_hi[:, -1], progress[:, -1]
    stop_progress = k_end * k_end * limits.stop_time_s / 2.0  # nominal time while braking
    g_stop = np.clip(g0 + limits.max_acceleration * (progress_end + stop_progress), 0.0, top)
    return reaction, g_stop * stop_progress


def _k_bound(
    k0: float, rate: float, period: float, taus: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The highest k at each tau >= 0 after a state at k0, and the nominal task time the
    robot may have advanced by then (the integral of that k). The governor steps once a
    period, and the robot moves at the k it reaches for the whole period: a period ahead."""
    if not math.isfinite(rate):  # any k at once
        return np.ones_like(taus), taus
    k0 = min(1.0, k0 + rate * period)
    if k0 >= 1.0:
        return np.ones_like(taus), taus
    full_at = (1.0 - k0) / rate
    rising = np.minimum(taus, full_at)
    progress = k0 * rising + rate * rising * rising / 2.0 + np.maximum(taus - full_at, 0.0)
    return k0 + rate * rising, progress


@dataclass(frozen=True)
class SeparationParameters:
    """The configurable terms of S (SI units).

    t_r: robot reaction time T_R (detection to the start of braking), s.
    t_s: robot stopping time T_S, s.
    b: robot stopping distance B, m.
    c: intrusion distance C (ISO 13855, 8 (d - 14) mm for 14 < d <= 40 mm), m.
    z_s: human position uncertainty Z_S (sensing), m.
    z_r: robot position uncertainty Z_R, m.
    nu: warning-distance factor (> 1): full speed from nu * S.
    human_speed: ISO 13855 constant approach speed of the constant mode, m/s.
    human_speed_near: the faster hand/arm speed used within `near_distance`, m/s.
    near_distance: separation below which `human_speed_near` applies, m.
    """

    t_r: float = 0.15
    t_s: float = 0.30
    b: float = 0.075
    c: float = 0.208
    z_s: float = 0.10
    z_r: float = 0.02
    nu: float = 2.0
    human_speed: float = 1.6
    human_speed_near: float = 2.0
    near_distance: float = 0.5

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{field.name} must be finite and >= 0, got {value}")
        if self.nu <= 1.0:
            raise ValueError(f"nu must be > 1 (the warning distance beyond S), got {self.nu}")
        # A slower "near" speed would shrink S exactly where the worker is closest.
        if self.human_speed_near < self.human_speed:
            raise ValueError("human_speed_near must be >= human_speed")

    @property
    def static_margin(self) -> float:
        """B + C + Z_S + Z_R: the part of S that does not depend on any speed, m."""
        return self.b + self.c + self.z_s + self.z_r


@dataclass(frozen=True)
class SeparationTerms:
    """Every term of one S evaluation, so that a slowdown can be explained.

    v_h and v_r are the speeds that entered S (approach speeds clamped at 0, m/s);
    s = alpha [v_h t_r + v_h t_s + v_r t_r] + b + c + z_s + z_r and warning = nu * s, in m.
    """

    v_h: float
    v_r: float
    t_r: float
    t_s: float
    b: float
    c: float
    z_s: float
    z_r: float
    alpha: float
    s: float
    warning: float


def _finite(value: float, name: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def protective_separation(
    v_h: float, v_r: float, alpha: float, params: SeparationParameters
) -> SeparationTerms:
    """S = alpha [v_H T_R + v_H T_S + v_R T_R] + B + C + Z_S + Z_R (Costanzo eq. 2).

    Negative approach speeds (moving apart) count as 0. ISO/TS 15066 uses the speed *towards*
    the other party; a receding speed would make the velocity terms negative and eat into
    B + C + Z_S + Z_R, the stopping, intrusion and uncertainty margins, which hold whatever the
    motion, and a person can turn round within T_R + T_S. So S >= the static margin always.
    """
    v_h = max(_finite(v_h, "v_h"), 0.0)
    v_r = max(_finite(v_r, "v_r"), 0.0)
    alpha = _finite(alpha, "alpha")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    p = params
    s = alpha * (v_h * p.t_r + v_h * p.t_s + v_r * p.t_r) + p.static_margin
    return SeparationTerms(
        v_h=v_h,
        v_r=v_r,
        t_r=p.t_r,
        t_s=p.t_s,
        b=p.b,
        c=p.c,
        z_s=p.z_s,
        z_r=p.z_r,
        alpha=alpha,
        s=s,
        warning=p.nu * s,
    )


def _iso_human_speed(distance: float, v_r: float, params: SeparationParameters) -> float:
    """The constant ISO 13855 human speed for the constant form: 1.6 m/s, or 2.0 m/s near.

    2.0 m/s applies when the measured separation is under `near_distance` (0.5 m). ISO 13855
    also applies it when the separation distance computed with 1.6 m/s would be under 0.5 m
    (where it otherwise floors S at 0.5 m); using 2.0 m/s there gives an S at least as large
    as the standard's, and keeps S >= 0.5 m whenever d < 0.5 m, so k(d) has no jump at 0.5 m.
    """
    if distance < params.near_distance:
        return params.human_speed_near
    at_walking_speed = protective_separation(params.human_speed, v_r, 1.0, params).s
    if at_walking_speed < params.near_distance:
        return params.human_speed_near
    return params.human_speed


def constant_separation(
    distance: float, v_r: float, params: SeparationParameters
) -> SeparationTerms:
    """The baseline ISO/TS 15066 form (Costanzo eq. 1): constant v_H, alpha = 1.

    `distance` is the measured separation d (m), which selects v_H (see `_iso_human_speed`);
    `v_r` is the robot approach speed, clamped at 0 like in `protective_separation`.
    """
    distance = _checked_distance(distance)
    v_h = _iso_human_speed(distance, v_r, params)
    return protective_separation(v_h, v_r, 1.0, params)


# ---------------------------------------------------------------------------------------------
# Speed override k(d)
# ---------------------------------------------------------------------------------------------


def _checked_distance(distance: float) -> float:
    """A finite, non-negative distance, or ValueError.

    Infinity is refused as well: "nobody there" is the service's call (`present` is False), an
    infinite distance is never a measurement (geometry returns it for empty primitive sets).
    """
    distance = float(distance)
    if not (math.isfinite(distance) and distance >= 0.0):
        raise ValueError(f"distance must be finite and >= 0, got {distance}")
    return distance


def _quintic(x: FloatArray) -> FloatArray:
    return x**3 * (10.0 + x * (-15.0 + 6.0 * x))


def _smoothstep5(x: FloatArray) -> FloatArray:
    """10x^3 - 15x^4 + 6x^5 on [0, 1]: value, slope and curvature 0 at 0, 1 and 0 at 1.

    The upper half is evaluated as 1 - p(1 - x) (the polynomial is point-symmetric about 0.5;
    1 - x is exact there): evaluated directly, rounding pushes it above 1 just below x = 1 and
    makes it decrease by an ulp here and there, and k must stay in [0, 1] and never decrease
    as the worker moves away.
    """
    return np.where(x <= 0.5, _quintic(x), 1.0 - _quintic(1.0 - x))


def speed_override_array(distance: ArrayLike, s: ArrayLike, nu: float) -> FloatArray:
    """k(d) element-wise over broadcast `distance` and `s` (m); see `speed_override`."""
    d = np.asarray(distance, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    if not (np.isfinite(d).all() and (d >= 0.0).all()):
        raise ValueError("distance must be finite and >= 0")
    if not (np.isfinite(s).all() and (s >= 0.0).all()):
        raise ValueError("s must be finite and >= 0")
    if not (math.isfinite(nu) and nu > 1.0):
        raise ValueError(f"nu must be finite and > 1, got {nu}")
    width = (nu - 1.0) * s
    # S = 0 leaves no blend band: k steps from 0 at d = 0 to 1 above, the limit as S -> 0.
    safe_width = np.where(width > 0.0, width, 1.0)
    # A subnormal S overflows the ratio to +inf, which the clip below turns into k = 1.
    with np.errstate(over="ignore"):
        x = np.where(width > 0.0, (d - s) / safe_width, np.where(d > s, 1.0, 0.0))
    return _smoothstep5(np.clip(x, 0.0, 1.0))


def speed_override(distance: float, s: float, nu: float) -> float:
    """Speed scaling k in [0, 1] for the measured separation d and the protective distance S.

    k = 0 for d <= S, 1 for d >= nu*S, and 10x^3 - 15x^4 + 6x^5 with x = (d - S)/((nu - 1) S)
    between: continuous with continuous first and second derivatives in d, so the robot's time
    scaling sees no jerk spikes at either end of the band. Non-finite or negative d, S or an
    nu <= 1 raise ValueError.
    """
    # Through a one-element array, so that the scalar and the vectorised k agree to the bit
    # (numpy's scalar and SIMD power kernels can round differently).
    return float(speed_override_array(np.array([_checked_distance(distance)]), s, nu)[0])
