"""The safety decision: from the tracked closest pair and the robot state to a speed override.

Consumes the newest closest-point measurement (capture time, distance, the human point with
its Kalman velocity, the robot point with its Jacobian velocity, the human point's
temperature), the robot state's stamp, stopping time, applied k and rise rate, and the time
now (all seconds on one clock: wall time in realtime, simulation time in lockstep). Produces
a `Decision`: k in [0, 1] with every term of S that explains it, the mode (fis, constant,
fail_safe) and the reason. Pure: no zenoh, no environment, no clock of its own.

- fis: v_H and v_R are the approach speeds on the line between the closest points (Costanzo
  eqs. 13-14), alpha comes from the fuzzy system on d_dot = -(v_H + v_R), p_R_dot . p_H_dot
  and the temperature, S is eq. 2 and k the C2 blend between S and nu*S.
- constant: the ISO/TS 15066 baseline, S with the constant human speed and alpha = 1.
  The fis mode takes this form too while the human speed is not yet measured (a Kalman
  track just started or restarted: its velocity, 0 with a standard deviation of 1.6 m/s,
  says nothing of how fast the person comes).
- fail_safe (k = 0): no closest-point measurement yet, one older than its timeout or than
  T_R (S covers the person's motion for T_R after the capture, no longer), a stale robot
  state, a stamp from the future (beyond `max_clock_skew_s`), an input that is not finite
  (a missing, non-finite or implausible temperature, outside `plausible_temperature_c`, is
  not: the FIS takes skin, the riskier reading), or
  a person lost from view within nu*S of the robot (nobody measured, or only something
  further than they could have gone), then for `lost_person_hold_s` of valid measurements
  whoever is seen meanwhile; a sighting within nu*S in the hold's last closest-point timeout
  is kept in view when it ends, like any other. `hold_at_start` (the service's, which may
  be a restart into a running cell) holds as if a person had been lost at the robot: whom
  the process before held for went with it. The reason says which.

With a region prediction (F-PREMO eq. 2: the predicted region closest to the robot), fresh
and not "no region": the robot is slowed as if the hand were already in that region, k =
min(k, k(d_region)) with d_region the gap between the region's volume (the one the prediction
carries, else the default cell's box of that label) and the robot's link spheres now and
along the reaction-and-stopping horizon (the next path segment), and the same S.
Without a prediction the override is exactly the one above.

S_R and B bound the robot's travel towards the person, not its speed at the capture alone
(`separation.robot_travel`): v_R T_R is the most any link sphere may make up on its gap to
the person over T_R plus one control period from the capture, while the governor may
raise k by the robot state's rise rate (up to 1) and the path may speed up by
`robot_max_acceleration_m_s2` (up to `robot_max_speed_m_s`); B is never smaller than the
most it may travel while it then brakes over T_S at constant deceleration. T_S is the
robot's reported stopping time when it is longer than the configured one. With
`measured_latency`, T_R is the p99 of the measured reaction times when that is larger than
the configured T_R (never smaller): capture to the moment the robot stops acting on the
measurement, which is the capture-to-apply latency of the next one plus the time between
the two, the whole time S must cover.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.regions import box_to_spheres_distance, region_bounds
from common.robot_model import RobotModel
from services.safety_fis.fuzzy import RiskFactorFis
from services.safety_fis.separation import (
    RobotLimits,
    SeparationParameters,
    SeparationTerms,
    approach_speeds,
    constant_separation,
    protective_separation,
    robot_travel,
    speed_override,
)

Mode = Literal["fis", "constant", "fail_safe"]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MonitorConfig:
    mode: Literal["fis", "constant"] = "fis"
    separation: SeparationParameters = field(default_factory=SeparationParameters)
    closest_timeout_s: float = 0.15  # ~4 frame periods at 30 Hz
    robot_state_timeout_s: float = 0.05  # ~6 state periods at 125 Hz
    unknown_temperature_c: float = 36.0  # no thermal reading: assume skin (the riskier)
    # A reading outside this band is no surface of a workcell but a dead pixel or a fault:
    # unknown, not "cold" (which would lower alpha).
    plausible_temperature_c: tuple[float, float] = (10.0, 60.0)
    # A stamp this far ahead of now is a clock out of step, not a fresh measurement.
    max_clock_skew_s: float = 0.005
    measured_latency: bool = False
    latency_window: int = 500
    prediction_timeout_s: float = 0.3
    # A person lost from view while within nu*S (slowing or stopped) holds the robot stopped
    # for this long of valid measurements, whoever is seen meanwhile: a worker does not
    # vanish beside the robot, perception lost them.
    lost_person_hold_s: float = 1.0
    # A Kalman velocity less certain than this (standard deviation, m/s) is no measurement
    # of the human speed: a track just started has 1.6 m/s, its first update about 0.78 m/s
    # and its second about 0.54. S then takes the ISO/TS 15066 constant speed (eq. 1), not
    # a speed of 0. At the first update the estimate is still pulled towards the new
    # track's 0: 1.58 m/s for a hand coming at 2.0 (S 0.19 m short); at the second 1.95.
    max_velocity_sigma: float = 0.6
    # The fastest any point of the robot moves (m/s) and its velocity changes (m/s^2) at
    # k = 1: how much faster than measured it may approach before it stops, as k rises and
    # along its path. The demo cell's SIA5D task reaches 0.89 m/s and 3.7 m/s^2.
    robot_max_speed_m_s: float = 1.0
    robot_max_acceleration_m_s2: float = 4.0

    def __post_init__(self) -> None:
        if self.closest_timeout_s <= 0 or self.robot_state_timeout_s <= 0:
            raise ValueError("timeouts must be positive")
        if not self.max_velocity_sigma > 0:
            raise ValueError("max_velocity_sigma must be positive")
        if not (math.isfinite(self.lost_person_hold_s) and self.lost_person_hold_s >= 0):
            raise ValueError("lost_person_hold_s must be finite and not negative")
        if self.latency_window < 10:
            raise ValueError("latency_window must hold at least 10 samples")
        if not self.max_clock_skew_s >= 0:
            raise ValueError("max_clock_skew_s must not be negative")
        for name in ("robot_max_speed_m_s", "robot_max_acceleration_m_s2"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be finite and positive")


@dataclass(frozen=True)
class ClosestMeasurement:
    """One closest-point message, as the monitor needs it."""

    capture_s: float
    present: bool
    distance_m: float = math.inf
    human_point: FloatArray = field(default_factory=lambda: np.zeros(3))
    human_velocity: FloatArray = field(default_factory=lambda: np.zeros(3))
    robot_point: FloatArray = field(default_factory=lambda: np.zeros(3))
    robot_velocity: FloatArray = field(default_factory=lambda: np.zeros(3))
    temperature_c: float | None = None
    # The largest standard deviation of the human velocity's components (m/s); unknown
    # (the default, or not finite) counts as a velocity not yet measured.
    human_velocity_sigma: float = math.inf
    # The robot state whose joint velocities gave `robot_velocity`: its k and its stamp (s).
    # Unknown k (the default) counts as a robot that may be at full speed on any path.
    robot_k: float | None = None
    robot_state_s: float | None = None
    # Every link sphere's distance to its nearest human point beyond `distance_m` and its
    # approach speed towards it (empty: the closest point alone).
    sphere_gaps: FloatArray = field(default_factory=lambda: np.zeros(0))
    sphere_approach: FloatArray = field(default_factory=lambda: np.zeros(0))


def velocity_sigma(covariance: ArrayLike) -> float:
    """The largest standard deviation of the velocity in a 6x6 (position, velocity)
    covariance; not finite when the covariance is not."""
    variances = np.diagonal(np.asarray(covariance, dtype=np.float64))[3:6]
    return math.sqrt(float(np.max(variances))) if np.all(variances >= 0) else math.nan


@dataclass(frozen=True)
class RobotStatus:
    stamp_s: float
    stop_time_s: float
    # Link spheres (N, 4) now and where the robot will be along T_R + T_S on its current
    # joint velocities: the path segment a predicted reach must keep clear of.
    spheres_ahead: FloatArray | None = None
    # The bridge's governor and gate: the most k rises per second (the default knows nothing:
    # any k at once), and its control period, by which the robot acts on an override longer
    # than T_R (the default: the longest the bridge allows, half its 0.1 s watchdog).
    rise_rate_per_s: float = math.inf
    control_period_s: float = 0.05


@dataclass(frozen=True)
class ReachPrediction:
    capture_s: float
    region: int  # the predicted region closest to the robot; -1: no region
    # Its volume as the predictor's model knows it; None: the default cell's box of `region`.
    volume: tuple[FloatArray, FloatArray] | None = None

    def region_volume(self) -> tuple[FloatArray, FloatArray] | None:
        if self.volume is not None:
            return self.volume
        lower, upper = region_bounds()
        if not 0 <= self.region < len(lower):
            return None
        return lower[self.region], upper[self.region]


def horizon_s(params: SeparationParameters, robot: RobotStatus, t_r: float) -> float:
    """How far ahead the robot's path matters: reaction (`t_r`, the one in force) plus
    stopping."""
    return t_r + max(params.t_s, robot.stop_time_s)


# Where along the reaction-and-stopping horizon the robot's path is sampled for a predicted
# reach, besides now: a coarse sweep of the next path segment, not its swept volume.
PATH_SAMPLES = (1 / 3, 2 / 3, 1.0)


def path_spheres(
    model: RobotModel, spheres_now: ArrayLike, q: ArrayLike, q_dot: ArrayLike, horizon: float,
    base: ArrayLike | None = None,
) -> FloatArray:  # fmt: skip
    """The robot's link spheres (N, 4) now and at a third, two thirds and the end of
    `horizon` on its current joint velocities, stacked: the path segment a predicted reach
    must keep clear of. `model` gives the link spheres at a joint position in the robot's
    base frame; `base` is that frame's pose (4 x 4) in the cell (None: the cell's origin)."""
    q, q_dot = np.asarray(q, dtype=float), np.asarray(q_dot, dtype=float)
    base = np.eye(4) if base is None else np.asarray(base, dtype=float)
    path = [np.asarray(spheres_now, dtype=float)]
    for fraction in PATH_SAMPLES:
        centres, radii, _ = model.link_spheres(q + q_dot * horizon * fraction)
        path.append(np.column_stack([centres @ base[:3, :3].T + base[:3, 3], radii]))
    return np.vstack(path)


@dataclass(frozen=True)
class Decision:
    k: float
    mode: Mode
    reason: str
    terms: SeparationTerms | None
    distance_m: float | None
    input_age_s: float | None
    d_dot: float = 0.0
    velocity_product: float = 0.0  # p_R_dot . p_H_dot
    temperature_c: float | None = None  # as the FIS took it (unknown: the assumed skin value)
    predicted_reach: bool = False  # k lowered by a region prediction, below the distance's


class SafetyMonitor:
    def __init__(self, config: MonitorConfig | None = None, fis: RiskFactorFis | None = None):
        self.config = config or MonitorConfig()
        self._fis = fis or RiskFactorFis()
        self._reaction_times: deque[float] = deque(maxlen=self.config.latency_window)
        self._near: tuple[float, float] | None = None  # (capture, d): last seen within nu*S
        self._lost_since: float | None = None  # first capture that could not be that person
        self._near_in_hold: tuple[float, float] | None = None  # the newest seen in the hold
        self._last_lost_capture = -math.inf
        # (capture, S's terms) of the last decision on a person in view: the S a predicted
        # reach is judged by when perception has just lost the person it was predicted from.
        self._recent_terms: tuple[float, SeparationTerms] | None = None
        self._newest_capture_s = -math.inf  # of the measurements decided on
        self.clock_steps_back = 0

    # -- latency -------------------------------------------------------------------------------

    def record_reaction_time(self, age_s: float) -> None:
        """A measured reaction time: how old a measurement was when the robot stopped acting
        on it (capture to the application of the next one: the latency plus the time until
        the next measurement took over), from the robot states."""
        if math.isfinite(age_s) and age_s >= 0:
            self._reaction_times.append(age_s)

    @property
    def reaction_samples(self) -> int:
        return len(self._reaction_times)

    @property
    def reaction_p99_s(self) -> float | None:
        if len(self._reaction_times) < 10:
            return None
        return float(np.percentile(self._reaction_times, 99))

    def reaction_time_s(self) -> float:
        configured = self.config.separation.t_r
        if not self.config.measured_latency:
            return configured  # and no percentile on every decision
        measured = self.reaction_p99_s
        return configured if measured is None else max(configured, measured)

    # -- decision ------------------------------------------------------------------------------

    def decide(
        self,
        closest: ClosestMeasurement | None,
        robot: RobotStatus | None,
        now_s: float,
        prediction: ReachPrediction | None = None,
    ) -> Decision:
        if closest is None:
            return fail_safe("no closest-point measurement yet", None)
        age = now_s - closest.capture_s
        timeout = min(self.config.closest_timeout_s, self.reaction_time_s())
        stale = self._stale("closest point", age, timeout)
        if stale is not None:
            return fail_safe(stale, age)
        if closest.capture_s < self._newest_capture_s:
            self._clock_stepped_back(closest.capture_s)
        self._newest_capture_s = closest.capture_s
        # A measurement the robot stops on for want of a robot state still shows whom
        # perception sees: the lost-person hold goes on counting, and a sighting is near.
        unusable = self._robot_unusable(robot, now_s)
        lost = self._lost_person(closest)
        if lost is not None:
            self._note_sighting_in_hold(closest, None if unusable else robot, age)
            return fail_safe(unusable or lost, age)
        if unusable is not None:
            self._note_stopped_sighting(closest)
            return fail_safe(unusable, age)
        try:
            if closest.present:
                decision = self._separation_decision(closest, robot, age)
                self._note_sighting(closest.capture_s, decision.distance_m, decision.k < 1.0)
                self._note_terms(closest.capture_s, decision.terms)
            else:
                decision = Decision(1.0, self.config.mode, "no person in view", None, None, age)
            return self._with_prediction(decision, robot, prediction, now_s)
        except ValueError as error:
            self._note_stopped_sighting(closest)
            return fail_safe(f"invalid input: {error}", age)

    def _clock_stepped_back(self, capture_s: float) -> None:
        """A fresh capture older than one decided on: the clocks stepped back (the service
        decides only the newest capture, and a lockstep simulator may start again). What is
        kept by capture time is brought back to it, each the cautious way: a hold runs its
        whole time again from here, a sighting is as recent as this capture, and the S of the
        last person in view is forgotten (a predicted reach with nobody in view then stops
        the robot), or a newer sighting could never replace it."""
        self.clock_steps_back += 1
        if self._near is not None:
            self._near = (min(self._near[0], capture_s), self._near[1])
        if self._near_in_hold is not None:
            self._near_in_hold = (min(self._near_in_hold[0], capture_s), self._near_in_hold[1])
        if self._lost_since is not None:
            self._lost_since = capture_s
        self._last_lost_capture = min(self._last_lost_capture, capture_s)
        self._recent_terms = None

    def _robot_unusable(self, robot: RobotStatus | None, now_s: float) -> str | None:
        """Why the robot state cannot be decided with, or None."""
        if robot is None:
            return "no robot state yet"
        return self._stale("robot state", now_s - robot.stamp_s,
                           self.config.robot_state_timeout_s)  # fmt: skip

    def _note_sighting(self, capture_s: float, distance_m: float, near: bool) -> None:
        """Keep the near sighting the lost-person hold starts from. Of one capture (sensor
        fusion replicas, decided in turn), the nearest near sighting stands: a replica that
        shows nobody within nu*S does not clear another's that did, whichever came first."""
        same_capture = self._near is not None and self._near[0] == capture_s
        if near:
            if not (same_capture and self._near[1] <= distance_m):
                self._near = (capture_s, distance_m)
        elif not same_capture:
            self._near = None

    def _note_stopped_sighting(self, closest: ClosestMeasurement) -> None:
        """The robot stops on this measurement (invalid input, no usable robot state): whoever
        it shows is a near sighting."""
        if closest.present and math.isfinite(closest.distance_m):
            self._note_sighting(closest.capture_s, float(closest.distance_m), near=True)

    def _stale(self, what: str, age: float, timeout: float) -> str | None:
        """Why an input of this age cannot be used, or None."""
        if not math.isfinite(age) or age > timeout:
            return f"{what} {age:.3f} s old (timeout {timeout:.3f} s)"
        if age < -self.config.max_clock_skew_s:
            return f"{what} stamped {-age:.3f} s in the future (clocks out of step?)"
        return None

    def hold_at_start(self) -> None:
        """A service's monitor starts holding, as for a person lost at the robot: restarted
        (or added as a replica) into a running cell, it cannot know whom the process before
        it held the robot for, lost from view beside it."""
        if self._near is None:
            self._near = (-math.inf, 0.0)

    def decide_least(
        self,
        measurements: Sequence[ClosestMeasurement],
        robot: RobotStatus | None,
        now_s: float,
        prediction: ReachPrediction | None = None,
    ) -> tuple[Decision, int]:
        """The decision of least k over several measurements of one capture (sensor fusion
        replicas that disagree), each decided in turn, and the index of its measurement."""
        decisions = [self.decide(m, robot, now_s, prediction) for m in measurements]
        chosen = min(range(len(decisions)), key=lambda i: decisions[i].k)
        return decisions[chosen], chosen

    def _lost_person(self, closest: ClosestMeasurement) -> str | None:
        """Why the robot is held for a person last seen within nu*S, or None.

        The person is lost when a measurement cannot be them: it has nobody, or its closest
        point is further than they could have gone since (2.0 m/s for at most the
        closest-point timeout, plus Z_S), another cluster far away while the near one is
        hidden. Once they are lost, the hold runs for `lost_person_hold_s` of measurements
        whoever is seen meanwhile: anyone in view could be someone else while they are
        still hidden, nearer, and coming at up to 2.0 m/s, which no sighting's own S covers.
        """
        if self._near is None or (closest.present and not math.isfinite(closest.distance_m)):
            return None  # an invalid distance is stopped (and not counted) as invalid input
        seen_s, distance = self._near
        if self._lost_since is None:
            params = self.config.separation
            # Unseen for longer than the timeout (the robot stopped on stale or invalid input
            # meanwhile), they could be anywhere by now; a far cluster still cannot vouch
            # for them, so their reach stops growing there.
            elapsed = min(max(closest.capture_s - seen_s, 0.0), self.config.closest_timeout_s)
            reach = distance + params.human_speed_near * elapsed + params.z_s
            if closest.present and closest.distance_m <= reach:
                return None
            self._lost_since = closest.capture_s
        else:
            # The hold counts measurements, not time: a gap in them (perception silent, the
            # robot stopped on the stale input meanwhile) counts as at most the closest-point
            # timeout, so the hold needs measurements to end, and yet always ends.
            gap = closest.capture_s - self._last_lost_capture
            if gap > self.config.closest_timeout_s:
                self._lost_since += gap - self.config.closest_timeout_s
        self._last_lost_capture = max(self._last_lost_capture, closest.capture_s)
        if closest.capture_s - self._lost_since > self.config.lost_person_hold_s:
            # Seen near at the end of the hold, they are the person to keep in view now:
            # hidden again at once (by the arm, say), they are held for again. Sightings
            # earlier in the hold do not carry over, or a flickering cluster within nu*S
            # would hold the robot without end.
            seen = self._near_in_hold
            recent = seen is not None and (
                closest.capture_s - seen[0] <= self.config.closest_timeout_s
            )
            self._near, self._near_in_hold, self._lost_since = seen if recent else None, None, None
            return self._lost_person(closest)
        if seen_s == -math.inf:
            hold_s = self.config.lost_person_hold_s
            return (f"starting: held for {hold_s:.1f} s of measurements (whom a process "
                    "before this one lost from view is not on record)")  # fmt: skip
        return (f"person lost from view {distance:.2f} m from the robot "
                f"{closest.capture_s - seen_s:.2f} s ago")  # fmt: skip

    def _note_sighting_in_hold(
        self, closest: ClosestMeasurement, robot: RobotStatus | None, age: float
    ) -> None:
        """Whoever is seen within nu*S during a hold is the near sighting the hold ends on
        (an invalid one, or one without a usable robot state, counts as near, as outside a
        hold)."""
        if not closest.present or not math.isfinite(closest.distance_m):
            return
        try:
            near = robot is None or self._separation_decision(closest, robot, age).k < 1.0
        except ValueError:
            near = True
        if near:
            self._near_in_hold = (closest.capture_s, float(closest.distance_m))

    def _with_prediction(
        self, decision: Decision, robot: RobotStatus, prediction: ReachPrediction | None,
        now_s: float,
    ) -> Decision:  # fmt: skip
        """The same decision, slower when a fresh prediction puts the hand in the robot's way
        (also when perception sees nobody: the person the prediction is of was in view a
        moment ago, so S is theirs then; with no such S, the robot stops)."""
        if prediction is None or prediction.region < 0 or decision.k <= 0.0:
            return decision
        stale = self._stale("region prediction", now_s - prediction.capture_s,
                            self.config.prediction_timeout_s)  # fmt: skip
        if stale is not None:
            if not now_s - prediction.capture_s > 0:  # from the future (clocks), or NaN
                raise ValueError(stale)
            return decision
        if robot.spheres_ahead is None:
            raise ValueError("a region prediction without the robot's path to judge it by")
        volume = prediction.region_volume()
        if volume is None:
            raise ValueError(f"predicted region {prediction.region} has no volume in this cell")
        if not np.all(np.asarray(volume[1], float) > np.asarray(volume[0], float)):
            # A point or a flat box is no region a hand reaches into: a corrupt volume.
            raise ValueError(f"predicted region {prediction.region}'s volume has no extent")
        spheres = np.asarray(robot.spheres_ahead, dtype=float)
        if spheres.ndim != 2 or spheres.shape[0] == 0 or spheres.shape[1] != 4:
            raise ValueError(f"robot path spheres of shape {spheres.shape}, not (N, 4)")
        gap = box_to_spheres_distance(*volume, spheres)
        if not math.isfinite(gap):
            raise ValueError(f"gap {gap} between the predicted region and the robot's path")
        terms = decision.terms or self._terms_since(prediction.capture_s)
        reason = f"predicted reach into region {prediction.region} ({gap:.2f} m from the robot)"
        if terms is None:
            return replace(decision, k=0.0, reason=f"{reason}, nobody in view to judge it by",
                           predicted_reach=True)  # fmt: skip
        k_region = speed_override(gap, terms.s, self.config.separation.nu)
        if k_region >= decision.k:
            return decision
        return replace(decision, k=k_region, reason=reason, terms=terms, predicted_reach=True)

    def _note_terms(self, capture_s: float, terms: SeparationTerms) -> None:
        """Keep S's terms of the newest capture; of one capture (replicas), the largest S."""
        recent = self._recent_terms
        if (
            recent is None
            or capture_s > recent[0]
            or (capture_s == recent[0] and terms.s > recent[1].s)
        ):
            self._recent_terms = (capture_s, terms)

    def _terms_since(self, capture_s: float) -> SeparationTerms | None:
        """S's terms of the last person in view, when seen no earlier than `capture_s` less
        a prediction timeout."""
        recent = self._recent_terms
        if recent is None or recent[0] < capture_s - self.config.prediction_timeout_s:
            return None
        return recent[1]

    def _separation_decision(
        self, closest: ClosestMeasurement, robot: RobotStatus, age: float
    ) -> Decision:
        v_h, v_r = approach_speeds(closest.human_point, closest.human_velocity,
                                   closest.robot_point, closest.robot_velocity)  # fmt: skip
        distance = float(closest.distance_m)
        if not math.isfinite(distance) or distance < 0:
            raise ValueError(f"distance {distance}")
        d_dot = -(v_h + v_r)  # as measured: the fuzzy system's input
        params, v_r = self._robot_terms(robot, v_r, closest)
        product = float(np.dot(closest.robot_velocity, closest.human_velocity))
        temperature = closest.temperature_c
        low, high = self.config.plausible_temperature_c
        if temperature is None or not low <= temperature <= high:  # also NaN
            temperature = self.config.unknown_temperature_c
        speed_known = closest.human_velocity_sigma <= self.config.max_velocity_sigma
        if self.config.mode == "constant" or not speed_known:
            terms = constant_separation(distance, v_r, params)
        else:
            alpha = self._fis.alpha(d_dot, product, temperature)
            terms = protective_separation(v_h, v_r, alpha, params)
        k = speed_override(distance, terms.s, params.nu)
        reason = "clear" if k >= 1.0 else ("stop: d <= S" if k <= 0.0 else "slowing: d < nu*S")
        if not speed_known and self.config.mode == "fis":
            reason += " (human speed not yet tracked: the ISO constant speed)"
        return Decision(k, self.config.mode, reason, terms, distance, age, d_dot, product,
                        temperature)  # fmt: skip

    def alpha_without_temperature(self, decision: Decision) -> float | None:
        """The fuzzy alpha of the same instant had the temperature not been an input (the
        paper's alpha_old, fig. 15); None without a separation decision."""
        if decision.terms is None:
            return None
        return self._fis.alpha_old(decision.d_dot, decision.velocity_product)

    def _robot_terms(
        self, robot: RobotStatus, v_r: float, closest: ClosestMeasurement
    ) -> tuple[SeparationParameters, float]:
        """S's parameters for this robot state, and v_R: the robot's travel towards the
        human while it acts on older commands (T_R and a control period), over T_R."""
        base, config = self.config.separation, self.config
        t_r, t_s = self.reaction_time_s(), max(base.t_s, robot.stop_time_s)
        if not t_r > 0.0:
            raise ValueError(f"T_R {t_r}: the robot acts on a command for a while")
        limits = RobotLimits(config.robot_max_speed_m_s, config.robot_max_acceleration_m_s2,
                             robot.rise_rate_per_s, t_s, robot.control_period_s)  # fmt: skip
        state_s = closest.robot_state_s
        lead = state_s - closest.capture_s if state_s is not None else 0.0
        speeds = np.concatenate([[v_r], np.asarray(closest.sphere_approach, dtype=float)])
        gaps = np.concatenate([[0.0], np.asarray(closest.sphere_gaps, dtype=float)])
        window = t_r + robot.control_period_s
        travel = robot_travel(speeds, closest.robot_k, lead, window, limits, gaps)
        params = replace(base, t_r=t_r, t_s=t_s, b=max(base.b, travel.braking))
        return params, travel.reaction / t_r


def fail_safe(reason: str, age: float | None = None) -> Decision:
    """k = 0, and why."""
    return Decision(0.0, "fail_safe", reason, None, None, age)
