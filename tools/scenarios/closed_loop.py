"""One closed-loop scenario, in process and in lockstep: simulator, perception, safety, robot.

Consumes a seed, the safety mode (fis, the constant ISO/TS 15066 baseline, the ideal bound,
the floor analysis, or predict: the FIS with the reach predictor) and the scenario
settings; produces the run's time series and metrics. Every frame period (30 Hz) the
simulated cell is rendered around the robot's current pose, the perception pipeline finds
the people and the tracked closest pair, the safety monitor decides the speed override, and
the robot controller advances through the frame period in control periods (125 Hz) with the
same gate, watchdog and governor as the robot bridge. The override computed from a frame is
applied `latency_s` after that frame's capture: the loop's reaction time, which the
monitor's T_R must cover. Deterministic for a seed: no clock, no threads, no bus.

The ideal mode is not a monitor but the bound any monitor of this family meets: perception
replaced by the simulator's true distance and alpha at 0, so S is its floor B + C + Z_S +
Z_R. Whatever stops it stops every separation monitor with these terms that never takes
the distance larger than it is; its stop time is the least any of them can reach. The floor
mode is no monitor either (eq. 2 needs the velocity terms it leaves out): the FIS monitor on
perception with alpha held at 0, so S is the same floor (B larger only when the robot's own
braking distance is). Between it and the FIS is what the velocity terms cost; between it
and the ideal bound, what perception costs.

The predict mode is the FIS monitor with the reach-region predictor in the loop (F-PREMO:
the worker's points of every frame into the region model of `predictor_model`): k is also
at most k(d_region) when a reach is predicted into a region the robot's path over T_R + T_S
comes near. A frame is decided with the prediction of the frame before, as the safety FIS
has it: sensor fusion sends the closest pair before the worker's points, and the predictor
works on those after. Between it and the FIS is what slowing before the hand gets there
costs and what it buys.

The scenario (randomised by the seed): a worker with a random body walks in, works at the
table (reaches into the six boxes, a screwdriver in hand at times) near the robot, and walks
out; the mannequin, coat rack and tools are in the cell or not, at random.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from common.robot_model import sia5d
from services.predictor.features import FeatureConfig
from services.predictor.model import RegionModel
from services.predictor.predictor import RegionPredictor
from services.robot_bridge.arbiter import OverrideArbiter
from services.robot_bridge.controller import SimulatedController
from services.robot_bridge.speed_governor import SpeedGovernor
from services.robot_bridge.trajectory import default_sia5d_task
from services.safety_fis.monitor import (
    ClosestMeasurement,
    Decision,
    MonitorConfig,
    ReachPrediction,
    RobotStatus,
    SafetyMonitor,
    horizon_s,
    path_spheres,
    velocity_sigma,
)
from services.safety_fis.separation import (
    SeparationParameters,
    protective_separation,
    speed_override,
)
from services.sensor_fusion.person_check import DEFAULT_WEIGHTS, CheckJob, PersonCheck
from services.sensor_fusion.pipeline import PerceptionConfig, PerceptionPipeline, person_points
from services.sensor_fusion.tracking import robot_motion
from services.sensor_fusion.validation import VerdictBook
from services.workcell_sim.motion import Delayed
from services.workcell_sim.worker import Worker
from services.workcell_sim.world import Workcell
from tools.simcell import commissioned_cameras, pinhole, robot_geometry

Mode = Literal["fis", "constant", "ideal", "floor", "predict"]
MODES: tuple[Mode, ...] = ("fis", "constant", "ideal", "floor", "predict")


@dataclass(frozen=True)
class ScenarioConfig:
    duration_s: float = 16.0
    frame_rate_hz: float = 30.0
    control_rate_hz: float = 125.0
    background_frames: int = 12
    worker_delay_s: float = 0.5  # empty cell before the worker appears at the entry
    latency_s: float = 0.05  # capture to applied override in this loop
    stop_time_s: float = 0.3
    rise_rate_per_s: float = 2.0
    watchdog_timeout_s: float = 0.1
    decoy_probability: float = 0.5
    detector_interval_s: float = 0.5
    # The region model of the predict mode (python -m services.predictor default-model).
    # Not a setting of the other modes: their journaled runs do not depend on it.
    predictor_model: str = ""


NEAR_STOP_K = 0.01  # applied k below this: stopped or crawling


@dataclass
class Series:
    """Per frame: time, measured d, S, nu*S, k decided, k applied, alpha, true distance..."""

    t: list[float] = field(default_factory=list)
    distance: list[float] = field(default_factory=list)
    separation: list[float] = field(default_factory=list)
    warning: list[float] = field(default_factory=list)
    k_decided: list[float] = field(default_factory=list)
    k_applied: list[float] = field(default_factory=list)
    alpha: list[float] = field(default_factory=list)
    alpha_old: list[float] = field(default_factory=list)  # the same instant without temperature
    temperature: list[float] = field(default_factory=list)
    true_distance: list[float] = field(default_factory=list)
    robot_speed: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class ScenarioResult:
    seed: int
    mode: Mode
    duration_s: float
    min_margin_m: float  # min of d - S behind the override in force while the robot moved
    max_override_age_s: float  # capture to now of that override, at its oldest
    min_frame_margin_m: float  # min of the newest frame's d - S while moving (within latency)
    separation_violations: int
    # Simulator ground truth (the body and the tool in hand against the robot as rendered),
    # at every control period in which the robot moved (braking included).
    min_true_distance_moving_m: float
    contacts: int
    stop_time_s: float  # robot standing still while its task runs
    reduced_time_s: float
    cycles: float  # task cycles done (fractional)
    worker_present_s: float
    series: Series
    # Of the stop time, that on a fail-safe override (a person lost from view, an input
    # stale or invalid) rather than on d <= S. NaN: journaled before it was measured.
    stop_fail_safe_s: float = math.nan
    # Of the stop time, that on an override whose distance was below S's floor, its static
    # terms B + C + Z_S + Z_R: there no risk factor lets the robot move (NaN: journaled
    # before it was measured).
    stop_below_floor_s: float = math.nan
    # The separation against the truth rather than perception's distance: the true distance
    # at the capture of the override in force minus its S (S at its floor B + C + Z_S + Z_R
    # when perception saw nobody), least over the control periods of commanded motion.
    min_true_margin_m: float = math.nan
    # How far perception's distance exceeded the true one at its worst (Z_S covers it).
    max_distance_overestimate_m: float = math.nan
    # Stopped or crawling (applied k below NEAR_STOP_K): k(d) is flat at S, so a robot held
    # just outside S creeps at k of 1e-4 and would count as moving.
    near_stop_time_s: float = math.nan
    # The override decided lower on a predicted reach than on the distance (NaN: not the
    # predict mode, or journaled before it was measured).
    prediction_slowed_s: float = math.nan


@dataclass(frozen=True)
class _Pending:
    apply_s: float
    capture_s: float
    seq: int
    k: float
    margin_m: float  # d - S of the decision (inf without a person)
    fail_safe: bool
    true_margin_m: float  # the true distance at the capture minus that S (inf: nobody there)
    below_floor: bool  # its distance below S's floor B + C + Z_S + Z_R


class ClosedLoop:
    """The loop's state: world, perception, monitor, and the bridge's robot-side logic."""

    def __init__(self, seed: int, mode: Mode, config: ScenarioConfig) -> None:
        self.config = config
        rng = np.random.default_rng([seed, 7])
        worker = Worker.from_seed(seed, config.duration_s - config.worker_delay_s)
        decoys = bool(rng.random() < config.decoy_probability)
        self.cell = Workcell(Delayed(worker, config.worker_delay_s), seed=seed, decoys=decoys)
        self.model = sia5d()
        self.controller = SimulatedController(self.model, default_sia5d_task(self.model))
        self.governor = SpeedGovernor(config.stop_time_s, config.rise_rate_per_s)
        self.arbiter = OverrideArbiter(config.watchdog_timeout_s, int(0.1e9))
        monitor_config = MonitorConfig(mode="constant" if mode == "constant" else "fis")
        if mode == "floor":  # S at its floor on a new track too: an analysis, not a monitor
            monitor_config = replace(monitor_config, max_velocity_sigma=math.inf)
        self.monitor = SafetyMonitor(monitor_config, _NoRisk() if mode == "floor" else None)
        self.predictor = reach_predictor(config.predictor_model) if mode == "predict" else None
        self.prediction: ReachPrediction | None = None  # the newest, of the frame before
        # The backgrounds of a commissioned cell: fitted with the robot at the start of its
        # task, what it hid there learned as it ran with nobody in the cell (the worker and
        # the decoys are brought in later). One for every seed: a cell is commissioned once.
        cameras = commissioned_cameras(0, config.background_frames, config.frame_rate_hz)
        thermal = pinhole(next(s for s in self.cell.rig if s.kind == "thermal"))
        verdicts = VerdictBook()
        self.pipeline = PerceptionPipeline(PerceptionConfig(), dict(cameras), thermal, verdicts,
                                           thermal_viewpoint="kinect")  # fmt: skip
        kinect = pinhole(next(s for s in self.cell.rig if s.camera_id == "kinect"))
        self.person_check = PersonCheck(DEFAULT_WEIGHTS, kinect, thermal, verdicts)
        self.next_check_s = 0.0
        self.pending: list[_Pending] = []
        self.in_force: _Pending | None = None
        self.seq = 0
        self.margins: list[float] = []  # d - S behind the override in force, while moving
        self.ages: list[float] = []
        self.true_margins: list[float] = []  # the same against the true distance
        self.true_moving: list[float] = []  # true distances, each control period it moved

    def check_persons(self, t: float, frames, perception) -> None:
        """The detector, at its service's rate; it only leaves verdicts for later frames."""
        if t < self.next_check_s or not perception.clusters:
            return
        self.next_check_s = t + self.config.detector_interval_s
        clusters = {c.cluster_id: c.points for c in perception.clusters}
        self.person_check.run(CheckJob(t, frames.temperature_c["thermal"],
                                       frames.depth_mm["kinect"], clusters))  # fmt: skip

    def measurement(
        self, perception, q, q_dot, spheres, links, capture_s: float
    ) -> ClosestMeasurement:
        """What sensor fusion would send of `perception`, the robot at q, q_dot with its link
        spheres (N, 4) and their links as perception took them."""
        pair, tracked = perception.closest, perception.tracked
        if pair is None or tracked is None:
            return ClosestMeasurement(capture_s, present=False)
        motion = robot_motion(self.model, q, q_dot, spheres, links, pair)
        return ClosestMeasurement(
            capture_s, True, max(0.0, pair.distance_m), tracked.position, tracked.velocity,
            pair.robot_point, motion.point_velocity, perception.closest_temperature_c,
            velocity_sigma(tracked.covariance), self.governor.applied, capture_s,
            motion.sphere_gaps, motion.sphere_approach,
        )  # fmt: skip

    def predict(self, perception, spheres, t: float) -> None:
        """The predictor's region of this frame (F-PREMO eq. 2: of the predicted set, the
        one closest to the robot), as the safety FIS takes it, for the next frame's decision;
        none while the feature history fills."""
        if self.predictor is None:
            return
        points = person_points(perception.clusters)
        made = self.predictor.update(t, points, spheres)
        self.prediction = None if made is None else ReachPrediction(
            t, made.region_closest_to_robot, made.region_volume)  # fmt: skip

    def robot_status(self, t: float, q, q_dot, spheres, with_path: bool) -> RobotStatus:
        """The robot as the safety FIS knows it; `with_path`: also its link spheres along
        the reaction-and-stopping horizon (what a predicted reach is judged by)."""
        config = self.config
        status = RobotStatus(t, config.stop_time_s, rise_rate_per_s=config.rise_rate_per_s,
                             control_period_s=1.0 / config.control_rate_hz)  # fmt: skip
        if not with_path:
            return status
        horizon = horizon_s(self.monitor.config.separation, status, self.monitor.reaction_time_s())
        return replace(status, spheres_ahead=path_spheres(self.model, spheres, q, q_dot, horizon))

    def advance(self, t0: float, t1: float) -> None:
        """Control periods from t0 to t1: overrides that are due, gate, watchdog, governor."""
        period = 1.0 / self.config.control_rate_hz
        t = t0
        while t < t1 - 1e-9:
            dt = min(period, t1 - t)  # the last period of a frame may be a short one
            t += dt
            while self.pending and self.pending[0].apply_s <= t:
                entry = self.pending.pop(0)
                made_ns = round(entry.capture_s * 1e9)
                verdict = self.arbiter.offer(
                    "fis", entry.seq, made_ns, entry.k, made_ns, round(t * 1e9), t,
                    measurement_valid_s=self.monitor.reaction_time_s() + period,
                )  # fmt: skip
                if verdict.accepted:
                    self.in_force = entry
            k_override = self.arbiter.k_override(t)
            applied = self.governor.step(k_override, self.arbiter.k_watchdog(t), dt)
            self.controller.write_speed_override(applied)
            self.controller.step(dt)
            if k_override > 0.0 and self.in_force is not None:  # commanded motion, not braking
                self.margins.append(self.in_force.margin_m)
                self.true_margins.append(self.in_force.true_margin_m)
                self.ages.append(t - self.in_force.capture_s)
            if applied > 0.0:  # moving, braking included: where it is now against the truth
                q = self.controller.read_joint_state()[0]
                truth = self.cell.true_distance(t, robot_geometry(self.model, q))
                if truth is not None:
                    self.true_moving.append(truth)


def measured_margin(decision: Decision) -> float:
    """d - S of a decision, inf for one without a measured distance: nobody in view, or a
    predicted reach with nobody in view, judged by an earlier sighting's S."""
    if decision.terms is None or decision.distance_m is None:
        return math.inf
    return decision.distance_m - decision.terms.s


def run_scenario(seed: int, mode: Mode, config: ScenarioConfig | None = None) -> ScenarioResult:
    config = config or ScenarioConfig()
    loop = ClosedLoop(seed, mode, config)
    series = Series()
    frame_dt = 1.0 / config.frame_rate_hz
    frame_margins, overestimates = [], []
    stop_s = fail_safe_s = below_floor_s = reduced_s = present_s = near_stop_s = 0.0
    predicted_s = 0.0
    floor_s = protective_separation(0.0, 0.0, 0.0, loop.monitor.config.separation).s
    for i in range(round(config.duration_s / frame_dt)):
        t = i * frame_dt
        q, q_dot = loop.controller.read_joint_state()
        geometry = robot_geometry(loop.model, q)
        centres, radii, links = loop.model.link_spheres(q)
        frames = loop.cell.step(t, geometry)
        truth = frames.truth.min_distance_m
        perception = None
        if mode == "ideal":
            decision = ideal_decision(truth, loop.monitor.config.separation)
        else:
            spheres = np.column_stack([centres, radii])
            perception = loop.pipeline.process(frames.depth_mm, spheres, links, t,
                                               frames.temperature_c["thermal"])  # fmt: skip
            prediction = loop.prediction
            robot = loop.robot_status(t, q, q_dot, spheres, with_path=prediction is not None)
            measured = loop.measurement(perception, q, q_dot, spheres, links, t)
            decision = loop.monitor.decide(measured, robot, t, prediction)
            predicted_s += frame_dt if decision.predicted_reach else 0.0
            loop.predict(perception, spheres, t)
        loop.seq += 1
        margin = measured_margin(decision)
        s_true = decision.terms.s if decision.terms else floor_s
        true_margin = truth - s_true if truth is not None else math.inf
        if truth is not None and decision.distance_m is not None:
            overestimates.append(decision.distance_m - truth)
        below_floor = decision.distance_m is not None and decision.distance_m < floor_s
        loop.pending.append(_Pending(t + config.latency_s, t, loop.seq, decision.k, margin,
                                     decision.mode == "fail_safe", true_margin,
                                     below_floor))  # fmt: skip
        applied = loop.governor.applied
        moving = applied > 0.0 and float(np.linalg.norm(q_dot)) > 1e-6
        if moving:
            frame_margins.append(margin)
        near_stop_s += frame_dt if applied < NEAR_STOP_K else 0.0
        if applied == 0.0:
            stop_s += frame_dt
            fail_safe_s += frame_dt if loop.in_force and loop.in_force.fail_safe else 0.0
            below_floor_s += frame_dt if loop.in_force and loop.in_force.below_floor else 0.0
        elif applied < 1.0:
            reduced_s += frame_dt
        present_s += frame_dt if frames.truth.worker_present else 0.0
        alpha_old = loop.monitor.alpha_without_temperature(decision) if perception else None
        _record(series, t, decision, alpha_old, applied, truth, q_dot)
        if perception is not None:
            loop.check_persons(t, frames, perception)
        loop.advance(t, t + frame_dt)
    task = loop.controller.task
    # The separation invariant: the robot moves only on an override whose measurement had
    # d >= S, made at most T_R + one control period before (T_R covers the loop's latency).
    limit_s = loop.monitor.reaction_time_s() + 1.0 / config.control_rate_hz
    margins, ages = np.array(loop.margins), np.array(loop.ages)
    violations = int(np.count_nonzero((margins < 0.0) | (ages > limit_s + 1e-9)))
    return ScenarioResult(
        seed=seed, mode=mode, duration_s=config.duration_s,
        min_margin_m=float(margins.min()) if len(margins) else math.inf,
        max_override_age_s=float(ages.max()) if len(ages) else 0.0,
        min_frame_margin_m=min(frame_margins, default=math.inf),
        separation_violations=violations,
        min_true_distance_moving_m=min(loop.true_moving, default=math.inf),
        contacts=sum(d <= 0.0 for d in loop.true_moving),
        stop_time_s=stop_s, reduced_time_s=reduced_s,
        cycles=loop.controller.tau / task.period, worker_present_s=present_s, series=series,
        stop_fail_safe_s=fail_safe_s, stop_below_floor_s=below_floor_s,
        min_true_margin_m=min(loop.true_margins, default=math.inf),
        max_distance_overestimate_m=max(overestimates, default=-math.inf),
        near_stop_time_s=near_stop_s,
        prediction_slowed_s=predicted_s if mode == "predict" else math.nan,
    )  # fmt: skip


def ideal_decision(true_distance_m: float | None, params: SeparationParameters) -> Decision:
    """k from the true distance with S at its floor (alpha = 0): the ideal bound."""
    if true_distance_m is None:
        return Decision(1.0, "fis", "ideal: nobody in the cell", None, None, 0.0)
    terms = protective_separation(0.0, 0.0, 0.0, params)
    distance = max(0.0, true_distance_m)
    k = speed_override(distance, terms.s, params.nu)
    return Decision(k, "fis", "ideal: true distance, S at its floor", terms, distance, 0.0)


def reach_predictor(model_path: str) -> RegionPredictor:
    """The predict mode's predictor, on the region model at `model_path`."""
    if not model_path:
        raise ValueError("the predict mode needs a region model (predictor_model); "
                         "python -m services.predictor default-model makes one")  # fmt: skip
    model = RegionModel.load(Path(model_path), expected=FeatureConfig())
    return RegionPredictor(model)


class _NoRisk:
    """A risk factor of 0 whatever the inputs: S at its floor (the floor mode)."""

    def alpha(self, d_dot: float, velocity_product: float, temperature: float) -> float:
        return 0.0

    def alpha_old(self, d_dot: float, velocity_product: float) -> float:
        return 0.0


def _record(series: Series, t, decision, alpha_old, applied, truth, q_dot) -> None:
    terms = decision.terms
    series.t.append(t)
    series.distance.append(decision.distance_m if decision.distance_m is not None else math.nan)
    series.separation.append(terms.s if terms is not None else math.nan)
    series.warning.append(terms.warning if terms is not None else math.nan)
    series.alpha.append(terms.alpha if terms is not None else math.nan)
    series.alpha_old.append(alpha_old if alpha_old is not None else math.nan)
    series.k_decided.append(decision.k)
    series.k_applied.append(applied)
    series.true_distance.append(truth if truth is not None else math.nan)
    temperature = decision.temperature_c
    series.temperature.append(temperature if temperature is not None else math.nan)
    series.robot_speed.append(float(np.linalg.norm(q_dot)))


def cycles_without_person(config: ScenarioConfig | None = None) -> float:
    """Task cycles the robot completes in the scenario's duration with nobody in the cell
    (k = 1 throughout, after the governor's rise from 0)."""
    config = config or ScenarioConfig()
    model = sia5d()
    controller = SimulatedController(model, default_sia5d_task(model))
    governor = SpeedGovernor(config.stop_time_s, config.rise_rate_per_s)
    dt = 1.0 / config.control_rate_hz
    for i in range(round(config.duration_s / dt)):
        # As in the loop, the robot holds still until the first override reaches it.
        k = 1.0 if (i + 1) * dt >= config.latency_s else 0.0
        controller.write_speed_override(governor.step(k, k, dt))
        controller.step(dt)
    return controller.tau / controller.task.period
