"""Procedural worker: a seeded, fully deterministic script of reaches and idle motions.

The worker stands at the station (x ~ 1.15, y = 0) facing the robot (-x), hands resting on the
table edge. A ``WorkerScript`` is a time line generated from a seed: reaches into one of the six
parts boxes (``ReachEvent``) and movements that never enter a box (``IdleMotion``), optionally
framed by walking in from outside the cell and walking out again. ``Worker`` turns the script
into poses.

How a pose is made: the torso is a rigid chain rotated about the pelvis (heading, forward
pitch, upper-body twist, sideways roll); each hand follows a target, and the arm between the
shoulder and the hand comes from analytic two-link inverse kinematics with a natural swivel
(elbow down and out). For a reach the torso lean and twist are solved so that the grasp point
is comfortably within the arm's reach; far boxes therefore make the worker lean further.

Reach paths are quadratic Bezier curves through a via point lifted over the box walls and
slightly to the side, traversed with the 5th-order minimum-jerk time profile.

Ground truth: a reach starts when the hand leaves rest and ends when the ``*_hand`` keypoint
first enters the target box region (the box footprint, from the table up to 0.25 m above the
box top).
"""

from __future__ import annotations

import bisect
import logging
from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.workcell_sim.body import (
    KEYPOINT_INDEX,
    KEYPOINTS,
    BodyDimensions,
    BodyPose,
    Capsules,
    body_capsules,
)
from services.workcell_sim.scene import default_layout

logger = logging.getLogger(__name__)

Vec = NDArray[np.float64]
Hand = Literal["left", "right"]
HANDS: tuple[Hand, Hand] = ("left", "right")
_PREFIX = {"left": "l", "right": "r"}

# --- Cell layout (from scene.py's CellLayout, the one definition of the cell) -------------
_LAYOUT = default_layout()
TABLE_Z = 0.0
FLOOR_Z = _LAYOUT.floor_z
ROW_X = tuple(sorted({x for x, _ in _LAYOUT.box_centres_xy}))  # row 0 nearer the robot
COL_Y = tuple(sorted({y for _, y in _LAYOUT.box_centres_xy}))  # col 0 on the worker's left
BOX_HALF_SIZE = (_LAYOUT.box_size[0] / 2, _LAYOUT.box_size[1] / 2)
BOX_TOP_Z = _LAYOUT.box_size[2]
REGION_HEADROOM = _LAYOUT.region_height_above_rim
REGION_TOP_Z = BOX_TOP_Z + REGION_HEADROOM
REGION_CENTRES: Vec = np.array(_LAYOUT.box_centres_xy, dtype=np.float64)  # row*3 + col
N_REGIONS = len(REGION_CENTRES)
SHARED_AREA_X = (ROW_X[0] - BOX_HALF_SIZE[0], ROW_X[-1] + BOX_HALF_SIZE[0])
SHARED_AREA_Y = (COL_Y[0] - BOX_HALF_SIZE[1], COL_Y[-1] + BOX_HALF_SIZE[1])

STATION_XY = _LAYOUT.worker_station_xy
ENTRY_X = 2.5  # where a walking worker appears or disappears, outside the cell
TABLE_EDGE_X = _LAYOUT.table_max_xy[0]  # the worker's edge of the table
REST_HAND_X = 0.91  # palm centres of resting hands, just inside the table edge

# --- Motion parameters -------------------------------------------------------------------
REACH_MARGIN = 0.97  # fraction of the arm's length used at a grasp; the rest is slack
REST_MARGIN = 0.99  # a hand resting on the table hangs from a nearly straight arm
PROTRACTION_M = 0.04  # how far the scapula slides the shoulder towards a far target
MAX_PITCH = np.radians(45.0)
MAX_TWIST = np.radians(25.0)
BASE_SWIVEL = np.radians(25.0)
# A resting hand lies nearly flat; a person whose wrists cannot get that low (short arms for
# the table height) tilts the hand, fingertips on the table, before leaning on the table.
REST_TILTS = np.radians(np.arange(5.0, 41.0, 5.0))
MAX_REST_PITCH = np.radians(10.0)
GRASP_TILT = np.radians(50.0)  # fingers point down into the box when picking
TOOL_TILT = np.radians(10.0)
FORWARD = np.array([-1.0, 0.0, 0.0])  # the way the worker faces at the station
STEP_LENGTH = 0.65
SETTLE_S = 0.8  # hands from hanging to the table after arriving, and back before leaving
TURN_S = 0.9


class ReachTruth(NamedTuple):
    """What the worker is reaching for at an instant; region -1 and Nones when not reaching."""

    region: int
    start_s: float | None
    end_s: float | None
    hand: Hand | None


NO_REACH = ReachTruth(-1, None, None, None)


# --- Geometry helpers --------------------------------------------------------------------
def regions_of(points: ArrayLike) -> NDArray[np.int64]:
    """Region index of each point (N, 3), -1 outside every box region."""
    return _LAYOUT.regions_of_points(points)


def region_of(point: ArrayLike) -> int:
    """Region index of one point, -1 outside every box region."""
    return int(regions_of(point)[0])


def in_region(point: ArrayLike, region: int) -> bool:
    return region_of(point) == region


def nearest_hand(region: int) -> Hand:
    """The hand on the box's side; the centre column goes to the right hand."""
    return "left" if REGION_CENTRES[region, 1] < 0 else "right"


def _station_outward(hand: str) -> Vec:
    """The hand's lateral side for a worker facing -x: right is +y."""
    return np.array([0.0, 1.0 if hand == "right" else -1.0, 0.0])


def _unit(v: Vec) -> Vec:
    return v / np.linalg.norm(v)


def _lerp(a: Vec, b: Vec, s: float) -> Vec:
    return a + (b - a) * s


def minimum_jerk(tau: ArrayLike) -> NDArray[np.float64] | float:
    """Minimum-jerk position profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1]."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    s = t**3 * (10.0 - 15.0 * t + 6.0 * t * t)
    return float(s) if s.ndim == 0 else s


def minimum_jerk_rate(tau: ArrayLike) -> NDArray[np.float64] | float:
    """ds/dtau of the minimum-jerk profile: 30 tau^2 (1 - tau)^2, zero outside [0, 1]."""
    t = np.asarray(tau, dtype=float)
    r = np.where((t >= 0) & (t <= 1), 30.0 * t * t * (1.0 - t) ** 2, 0.0)
    return float(r) if r.ndim == 0 else r


def _bezier(p0: Vec, via: Vec, p1: Vec, s: float) -> Vec:
    """Quadratic Bezier from p0 to p1 that passes through ``via`` at s = 0.5."""
    control = 2.0 * via - 0.5 * (p0 + p1)
    return (1 - s) ** 2 * p0 + 2 * s * (1 - s) * control + s * s * p1


def _smoothstep(x: float, lo: float, hi: float) -> float:
    u = min(max((x - lo) / (hi - lo), 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def solve_arm_ik(
    shoulder: ArrayLike,
    target: ArrayLike,
    upper_len: float,
    lower_len: float,
    swivel_rad: float,
    outward: ArrayLike,
    forward: ArrayLike,
) -> tuple[Vec, Vec]:
    """Elbow and end point of a two-link arm from ``shoulder`` towards ``target``.

    The elbow lies on the circle of solutions around the shoulder-target axis. Its zero is the
    natural elbow direction, down and a little back while the arm is below the shoulder,
    turning outwards as the arm rises (a fixed reference would be parallel to some arm
    direction and make the elbow flip there); ``swivel_rad`` turns a lowered arm's elbow
    further towards ``outward``, the arm's lateral side, for positive angles (a raised elbow
    already points outwards). ``forward`` is the body's facing.
    Targets out of reach (or too close) are moved along the axis to the nearest reachable
    point; the returned end point is where the arm actually ends.
    """
    s = np.asarray(shoulder, dtype=float)
    out = np.asarray(outward, dtype=float)
    fwd = np.asarray(forward, dtype=float)
    down = np.array([0.0, 0.0, -1.0])
    d = np.asarray(target, dtype=float) - s
    dist = float(np.linalg.norm(d))
    axis = d / dist if dist > 1e-9 else down
    # Shrink by a hair at full stretch so the elbow circle stays well defined.
    dist = float(np.clip(dist, abs(upper_len - lower_len) + 1e-9, (upper_len + lower_len) - 1e-9))
    cos_a = (upper_len**2 + dist**2 - lower_len**2) / (2.0 * upper_len * dist)
    cos_a = float(np.clip(cos_a, -1.0, 1.0))
    centre = s + axis * upper_len * cos_a
    radius = upper_len * np.sqrt(1.0 - cos_a * cos_a)

    raised = _smoothstep(float(axis[2]), -0.7, 0.8)
    lowered_ref = down - 0.4 * fwd + 0.2 * out
    raised_ref = out + 0.3 * down - 0.5 * fwd
    ref = (1.0 - raised) * lowered_ref + raised * raised_ref
    e1 = _unit(ref - (ref @ axis) * axis)
    # Same handedness for every pose of this arm, so positive swivel always means outwards.
    e2 = np.cross(axis, e1)
    if np.cross(fwd, down) @ out < 0:
        e2 = -e2
    swivel = swivel_rad * (1.0 - raised)
    elbow = centre + radius * (np.cos(swivel) * e1 + np.sin(swivel) * e2)
    return elbow, s + axis * dist


# --- Script ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReachEvent:
    """Reach into box ``region``: out in ``duration_s``, hold ``dwell_s``, back in ``return_s``.

    ``grasp_offset`` is the grasp point relative to the box centre at box-top height (x, y, z);
    ``via_lift`` is the via point's height above the box top and ``via_lateral`` its sideways
    offset towards the hand's outer side.
    """

    start_s: float
    region: int
    hand: Hand
    duration_s: float
    dwell_s: float
    return_s: float = 0.9
    grasp_offset: tuple[float, float, float] = (0.0, 0.0, 0.02)
    via_lift: float = 0.1
    via_lateral: float = 0.03
    swivel_bias: float = 0.0

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s + self.dwell_s + self.return_s


IdleKind = Literal["scratch_head", "adjust", "shift_weight", "lean_forward", "tool_reach"]
IDLE_KINDS: tuple[IdleKind, ...] = (
    "scratch_head",
    "adjust",
    "shift_weight",
    "lean_forward",
    "tool_reach",
)


@dataclass(frozen=True)
class IdleMotion:
    """A movement that never enters a box: ramp in ``rise_s``, hold ``hold_s``, ramp back.

    ``amplitude`` in [0, 1] scales the movement; ``side`` (+1 right, -1 left) chooses which
    way weight shifts or where the tool lies; ``hand`` moves for the hand motions.
    """

    start_s: float
    kind: IdleKind
    hand: Hand
    rise_s: float
    hold_s: float
    fall_s: float
    amplitude: float = 0.5
    side: int = 1

    @property
    def duration_s(self) -> float:
        return self.rise_s + self.hold_s + self.fall_s

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


Event = ReachEvent | IdleMotion


@dataclass(frozen=True)
class WorkerScript:
    """The time line of one worker; everything random about the worker is drawn here."""

    seed: int
    duration_s: float
    events: tuple[Event, ...]
    present: bool = True
    walk_in: bool = True
    walk_out: bool = True
    walk_speed: float = 0.8
    station_offset: tuple[float, float] = (0.0, 0.0)
    rest_offset: tuple[float, float] = (0.0, 0.0)
    swivel: tuple[float, float] = (BASE_SWIVEL, BASE_SWIVEL)
    sway_phase: tuple[float, float] = (0.0, 0.0)
    turn_left: bool = True

    @property
    def walk_s(self) -> float:
        """Duration of one walk between the entry and the station."""
        distance = ENTRY_X - (STATION_XY[0] + self.station_offset[0])
        # Minimum-jerk timing peaks at 1.875 x the mean speed: keep the peak at walk_speed.
        return 1.875 * distance / self.walk_speed

    @property
    def arrived_s(self) -> float:
        """When the worker stands at the station with the hands on the table."""
        return self.walk_s + SETTLE_S if self.walk_in else 0.0

    @property
    def leave_s(self) -> float:
        """When the worker lifts the hands to leave (the duration if it never leaves)."""
        if not self.walk_out:
            return self.duration_s
        return max(self.arrived_s, self.duration_s - (SETTLE_S + TURN_S + self.walk_s))

    @property
    def gone_s(self) -> float:
        """When a leaving worker has walked out of the cell (never, if it stays)."""
        return self.leave_s + SETTLE_S + TURN_S + self.walk_s if self.walk_out else np.inf

    @classmethod
    def generate(
        cls,
        seed: int,
        duration_s: float = 60.0,
        *,
        present: bool = True,
        walk_in: bool = True,
        walk_out: bool = True,
        reach_probability: float = 0.7,
        other_hand_probability: float = 0.15,
    ) -> WorkerScript:
        rng = np.random.default_rng(seed)
        script = cls(
            seed=seed,
            duration_s=duration_s,
            events=(),
            present=present,
            walk_in=walk_in,
            walk_out=walk_out,
            walk_speed=float(rng.uniform(0.9, 1.3)),
            station_offset=(float(rng.uniform(-0.03, 0.03)), float(rng.uniform(-0.04, 0.04))),
            rest_offset=(float(rng.uniform(-0.02, 0.02)), float(rng.uniform(-0.03, 0.03))),
            swivel=tuple(float(rng.uniform(0.3, 0.6)) for _ in HANDS),
            sway_phase=tuple(float(rng.uniform(0, 2 * np.pi)) for _ in range(2)),
            turn_left=bool(rng.random() < 0.5),
        )
        if not present:
            return script
        events: list[Event] = []
        t = script.arrived_s + float(rng.uniform(0.3, 1.5))
        while True:
            if rng.random() < reach_probability:
                event: Event = _random_reach(rng, t, other_hand_probability)
            else:
                event = _random_idle(rng, t)
            if event.end_s > script.leave_s - 0.3:
                break
            events.append(event)
            t = event.end_s + float(rng.uniform(0.3, 2.5))
        return replace(script, events=tuple(events))


def _random_reach(rng: np.random.Generator, start: float, other_hand_p: float) -> ReachEvent:
    region = int(rng.integers(N_REGIONS))
    hand = nearest_hand(region)
    # Nobody reaches across the body into a far corner box: the other hand only goes to the
    # centre column or the near row.
    crossable = region % 3 == 1 or region // 3 == 1
    if crossable and rng.random() < other_hand_p:
        hand = "left" if hand == "right" else "right"
    duration = float(rng.uniform(0.6, 1.4))
    return ReachEvent(
        start_s=start,
        region=region,
        hand=hand,
        duration_s=duration,
        dwell_s=float(rng.uniform(0.3, 1.0)),
        return_s=float(np.clip(duration * rng.uniform(0.85, 1.15), 0.6, 1.4)),
        grasp_offset=(
            float(rng.uniform(-0.04, 0.04)),
            float(rng.uniform(-0.05, 0.05)),
            # High enough that the fingertips, pointing down, stop at the box floor.
            float(rng.uniform(0.02, 0.05)),
        ),
        via_lift=float(rng.uniform(0.07, 0.15)),
        via_lateral=float(rng.uniform(0.0, 0.06)),
        swivel_bias=float(rng.uniform(-0.1, 0.15)),
    )


def _random_idle(rng: np.random.Generator, start: float) -> IdleMotion:
    kind = IDLE_KINDS[int(rng.integers(len(IDLE_KINDS)))]
    return IdleMotion(
        start_s=start,
        kind=kind,
        hand="right" if rng.random() < 0.75 else "left",
        rise_s=float(rng.uniform(0.7, 1.2)),
        hold_s=float(rng.uniform(0.4, 2.0)),
        fall_s=float(rng.uniform(0.7, 1.2)),
        amplitude=float(rng.uniform(0.0, 1.0)),
        side=1 if rng.random() < 0.5 else -1,
    )


# --- Kinematics --------------------------------------------------------------------------
@dataclass
class _State:
    """Everything a pose is made from at one instant (mutable while an instant is built)."""

    pelvis: Vec
    heading: float
    pitch: float
    twist: float
    roll: float
    targets: dict[str, Vec]
    hang: dict[str, float] = field(default_factory=lambda: {"left": 0.0, "right": 0.0})
    swing: float = 0.0  # arm swing angle while walking (rad), left arm forward when positive
    swivel_bias: dict[str, float] = field(default_factory=lambda: {"left": 0.0, "right": 0.0})
    # Hand direction: ``tilt`` below the horizontal towards the target when ``flat`` is 1,
    # along the shoulder-target line when ``flat`` is 0 (hanging, touching the body).
    tilt: dict[str, float] = field(default_factory=lambda: {"left": 0.0, "right": 0.0})
    flat: dict[str, float] = field(default_factory=lambda: {"left": 1.0, "right": 1.0})


def _cos_sin(angle: ArrayLike) -> tuple[Vec, Vec]:
    """Cosine and sine with a trailing axis, to scale 3-vectors by (arrays of) angles."""
    a = np.asarray(angle, dtype=float)[..., None]
    return np.cos(a), np.sin(a)


def _torso_axes(
    heading: float, pitch: ArrayLike, twist: ArrayLike, roll: ArrayLike = 0.0
) -> tuple[Vec, Vec, Vec]:
    """Forward, right and up of the upper body; twist > 0 brings the right shoulder forward.

    ``pitch``, ``twist`` and ``roll`` may be arrays: the axes then have shape (..., 3).
    """
    f0 = np.array([np.cos(heading), np.sin(heading), 0.0])
    r0 = np.array([np.sin(heading), -np.cos(heading), 0.0])
    u0 = np.array([0.0, 0.0, 1.0])
    ct, st = _cos_sin(twist)
    cp, sp = _cos_sin(pitch)
    cr, sr = _cos_sin(roll)
    f1 = ct * f0 - st * r0
    r1 = ct * r0 + st * f0
    u2 = cp * u0 + sp * f1
    f2 = cp * f1 - sp * u0
    u3 = cr * u2 + sr * r1
    r3 = cr * r1 - sr * u2
    return f2, r3, u3


def _torso_local(dims: BodyDimensions) -> dict[str, Vec]:
    """Torso keypoints in (forward, right, up) coordinates relative to the pelvis."""
    pelvis_h = dims.standing_height("pelvis")
    half = 0.5 * dims.shoulder_width
    shoulder_up = dims.standing_height("shoulder") - pelvis_h
    return {
        "sternum": np.array([0.0, 0.0, dims.standing_height("sternum") - pelvis_h]),
        "neck": np.array([-0.01, 0.0, dims.standing_height("neck") - pelvis_h]),
        "head": np.array([0.02, 0.0, dims.standing_height("head") - pelvis_h]),
        "l_shoulder": np.array([0.0, -half, shoulder_up]),
        "r_shoulder": np.array([0.0, half, shoulder_up]),
    }


def _place_torso(state: _State, local: dict[str, Vec]) -> tuple[dict[str, Vec], Vec, Vec]:
    f, r, u = _torso_axes(state.heading, state.pitch, state.twist, state.roll)
    points = {name: state.pelvis + v[0] * f + v[1] * r + v[2] * u for name, v in local.items()}
    points["pelvis"] = state.pelvis.copy()
    return points, f, r


def _shoulders_grid(
    pelvis: Vec, heading: float, local: dict[str, Vec], pitch: Vec, twist: Vec
) -> dict[str, Vec]:
    """Shoulder positions for every (pitch, twist) pair of a grid: arrays (..., 3)."""
    f, r, u = _torso_axes(heading, pitch, twist)
    out = {}
    for hand in HANDS:
        v = local[f"{_PREFIX[hand]}_shoulder"]
        out[hand] = pelvis + v[0] * f + v[1] * r + v[2] * u
    return out


def _solve_lean(
    pelvis: Vec,
    heading: float,
    dims: BodyDimensions,
    local: dict[str, Vec],
    required: dict[str, Vec],
    preferred: dict[str, Vec],
    margin: float = REACH_MARGIN,
    protraction_credit: float = 0.5 * PROTRACTION_M,
) -> tuple[float, float, bool]:
    """Least (pitch, twist) that brings every ``required`` wrist target within reach.

    ``preferred`` targets (a hand resting on the table) should stay reachable too, but they
    give way when both cannot hold. Effort: pitch^2 + 0.7 twist^2. The third value says
    whether the required targets could be reached at all (else: the closest approach).
    """
    pitch, twist = np.meshgrid(
        np.linspace(0.0, MAX_PITCH, 46), np.linspace(-MAX_TWIST, MAX_TWIST, 51), indexing="ij"
    )
    shoulders = _shoulders_grid(pelvis, heading, local, pitch, twist)
    # Protraction adds up to PROTRACTION_M, less when the target is not straight ahead.
    limit = margin * (dims.upper_arm_length + dims.forearm_length) + protraction_credit

    def excess(targets: dict[str, Vec]) -> Vec:
        worst = np.zeros(pitch.shape)
        for hand, target in targets.items():
            d = np.linalg.norm(shoulders[hand] - target, axis=-1)
            worst = np.maximum(worst, d - limit)
        return worst

    must, nice = excess(required), excess(preferred)
    cost = pitch**2 + 0.7 * twist**2 + np.where(nice > 0, 10.0, 0.0)
    feasible = must <= 0
    if not feasible.any():
        best = np.unravel_index(np.argmin(must), must.shape)
    else:
        best = np.unravel_index(np.argmin(np.where(feasible, cost, np.inf)), cost.shape)
    return float(pitch[best]), float(twist[best]), bool(feasible.any())


def _hand_direction(shoulder: Vec, target: Vec, forward: Vec, tilt: float, flat: float) -> Vec:
    """Unit vector from the wrist through the palm centre towards the fingertips."""
    along = _unit(target - shoulder)
    # Towards the target as seen from the shoulder, biased forward so that a shoulder leaning
    # over the hand does not turn the fingers back towards the body.
    horizontal = target - shoulder + 0.15 * _unit(np.array([forward[0], forward[1], 0.0]))
    horizontal[2] = 0.0
    lying = np.cos(tilt) * _unit(horizontal) - np.sin(tilt) * np.array([0.0, 0.0, 1.0])
    return _unit(_lerp(along, lying, flat))


def _protracted(shoulder: Vec, target: Vec, forward: Vec, dims: BodyDimensions) -> Vec:
    """Shoulder slid forward for a far target ahead, as the shoulder blade does when reaching.

    Only the forward part of the reach counts, so hanging arms do not pull the shoulder down.
    """
    d = target - shoulder
    dist = float(np.linalg.norm(d))
    demand = np.clip((dist - 0.8 * dims.arm_reach) / (0.2 * dims.arm_reach), 0.0, 1.0)
    ahead = max(0.0, float(d @ forward) / max(dist, 1e-9))
    return shoulder + forward * PROTRACTION_M * ahead * float(minimum_jerk(demand))


# --- Worker ------------------------------------------------------------------------------
class Worker:
    """Poses and ground truth of a ``WorkerScript`` performed by a body of ``dims``."""

    def __init__(self, script: WorkerScript, dims: BodyDimensions | None = None) -> None:
        self.script = script
        self.dims = dims or BodyDimensions()
        self._local = _torso_local(self.dims)
        sx, sy = STATION_XY[0] + script.station_offset[0], STATION_XY[1] + script.station_offset[1]
        self._station = np.array([sx, sy, FLOOR_Z + self.dims.standing_height("pelvis")])
        self._rest_tilt, self._rest_pitch, self._rest = self._choose_rest()
        self._events = tuple(sorted(script.events, key=lambda e: e.start_s))
        self._starts = [e.start_s for e in self._events]
        self._plans = [self._plan(e) for e in self._events]
        self._reaches = tuple(
            self._reach_truth(e) for e in self._events if isinstance(e, ReachEvent)
        )

    @classmethod
    def from_seed(
        cls,
        seed: int,
        duration_s: float = 60.0,
        *,
        vary_body: bool = True,
        **script_kwargs: bool | float,
    ) -> Worker:
        """A worker whose script and (when ``vary_body``) body both come from ``seed``."""
        script = WorkerScript.generate(seed, duration_s, **script_kwargs)
        rng = np.random.default_rng([seed, 1])
        return cls(script, BodyDimensions.sample(rng) if vary_body else None)

    def _rest_hands(self, tilt: float) -> dict[str, Vec]:
        """Resting hand keypoints for a hand tilt: fingertips touch the table."""
        d = self.dims
        fingers = max(d.hand_length - d.hand_radius - d.hand_centre_offset, 0.0)
        z = TABLE_Z + d.hand_radius + 0.005 + fingers * np.sin(tilt)
        x = REST_HAND_X + self.script.rest_offset[0]
        y = self._station[1] + self.script.rest_offset[1]
        half = 0.5 * d.shoulder_width + 0.02
        return {"left": np.array([x, y - half, z]), "right": np.array([x, y + half, z])}

    def _choose_rest(self) -> tuple[float, float, dict[str, Vec]]:
        """The flattest hand tilt that lets the hands rest without leaning more than a little."""
        for tilt in REST_TILTS:
            rest = self._rest_hands(float(tilt))
            wrists = {hand: self._wrist_goal(hand, p, float(tilt)) for hand, p in rest.items()}
            pitch, _, reachable = _solve_lean(
                self._station, np.pi, self.dims, self._local, wrists, {}, REST_MARGIN, 0.0
            )
            if reachable and pitch <= MAX_REST_PITCH:
                break
        if not reachable:
            logger.warning(
                "a %.2f m worker with %.2f m arms cannot rest the hands on the table; they hover",
                self.dims.stature,
                self.dims.upper_arm_length + self.dims.forearm_length,
            )
        return float(tilt), pitch, rest

    @property
    def duration_s(self) -> float:
        return self.script.duration_s

    @property
    def rest_hands(self) -> dict[str, Vec]:
        return {hand: p.copy() for hand, p in self._rest.items()}

    @property
    def reaches(self) -> tuple[ReachTruth, ...]:
        """Every reach of the script with its true start and end."""
        return self._reaches

    def present_at(self, t: float) -> bool:
        return self.script.present and 0.0 <= t <= self.script.gone_s

    def _event_index_at(self, t: float) -> int | None:
        i = bisect.bisect_right(self._starts, t) - 1
        return i if i >= 0 and t < self._events[i].end_s else None

    def event_at(self, t: float) -> Event | None:
        i = self._event_index_at(t)
        return None if i is None else self._events[i]

    def truth_at(self, t: float) -> ReachTruth:
        """The reach in progress at ``t`` (from leaving rest until the hand enters the box)."""
        for truth in self._reaches:
            if truth.start_s <= t <= truth.end_s:
                return truth
        return NO_REACH

    def pose_at(self, t: float) -> BodyPose | None:
        if not self.present_at(t):
            return None
        return self._compose(self._state_at(t))

    def capsules_at(self, t: float) -> Capsules | None:
        pose = self.pose_at(t)
        return None if pose is None else body_capsules(pose, self.dims)

    # -- building one instant --
    def _rest_state(self, t: float) -> _State:
        # Slow postural sway: a standing person is never perfectly still.
        ph = self.script.sway_phase
        sway = np.array(
            [
                0.006 * np.sin(2 * np.pi * 0.23 * t + ph[0]),
                0.01 * np.sin(2 * np.pi * 0.17 * t + ph[1]),
                0,
            ]
        )
        return _State(
            pelvis=self._station + sway,
            heading=np.pi,
            pitch=self._rest_pitch,
            twist=0.0,
            roll=0.0,
            targets={hand: p.copy() for hand, p in self._rest.items()},
            tilt={hand: self._rest_tilt for hand in HANDS},
        )

    def _state_at(self, t: float) -> _State:
        state = self._rest_state(t)
        s = self.script
        if s.walk_in and t < s.arrived_s:
            self._apply_walk_in(state, t)
        elif s.walk_out and t > s.leave_s:
            self._apply_walk_out(state, t - s.leave_s)
        else:
            i = self._event_index_at(t)
            if i is not None:
                self._plans[i](state, t)
        return state

    def _apply_walk(
        self, state: _State, progress: float, start_x: float, end_x: float, facing: float
    ) -> None:
        """Pelvis ``progress`` (0..1) of the way along the walk, with a bob and arm swing."""
        x = start_x + (end_x - start_x) * float(minimum_jerk(progress))
        travelled = abs(x - start_x)
        phase = np.pi * travelled / STEP_LENGTH
        state.pelvis = state.pelvis.copy()
        state.pelvis[0] = x
        state.pelvis[2] -= 0.025 * np.sin(phase) ** 2
        state.pelvis[1] += 0.02 * np.sin(phase)
        state.heading = facing
        state.pitch = 0.0
        state.hang = {"left": 1.0, "right": 1.0}
        speed = float(minimum_jerk_rate(progress))
        state.swing = np.radians(15.0) * np.sin(phase) * min(speed / 1.875, 1.0)

    def _apply_walk_in(self, state: _State, t: float) -> None:
        s = self.script
        if t < s.walk_s:
            self._apply_walk(state, t / s.walk_s, ENTRY_X, self._station[0], np.pi)
            return
        settle = float(minimum_jerk((t - s.walk_s) / SETTLE_S))
        state.hang = {"left": 1.0 - settle, "right": 1.0 - settle}
        state.pitch = self._rest_pitch * settle

    def _apply_walk_out(self, state: _State, dt: float) -> None:
        s = self.script
        if dt < SETTLE_S:
            lift = float(minimum_jerk(dt / SETTLE_S))
            state.hang = {"left": lift, "right": lift}
            state.pitch = self._rest_pitch * (1.0 - lift)
            return
        state.hang = {"left": 1.0, "right": 1.0}
        state.pitch = 0.0
        turn = float(minimum_jerk((dt - SETTLE_S) / TURN_S))
        state.heading = np.pi + (1.0 if s.turn_left else -1.0) * np.pi * turn
        if dt > SETTLE_S + TURN_S:
            facing = 2 * np.pi if s.turn_left else 0.0
            progress = (dt - SETTLE_S - TURN_S) / s.walk_s
            self._apply_walk(state, progress, self._station[0], ENTRY_X, facing)

    def _compose(self, state: _State) -> BodyPose:
        points, forward, right = _place_torso(state, self._local)
        for i, hand in enumerate(HANDS):
            prefix = _PREFIX[hand]
            outward = right if hand == "right" else -right
            shoulder = points[f"{prefix}_shoulder"]
            target = state.targets[hand]
            if state.hang[hand] > 0.0:
                hanging = self._hanging(shoulder, forward, outward, state, hand)
                target = _lerp(target, hanging, state.hang[hand])
            shoulder = _protracted(shoulder, target, forward, self.dims)
            flat = state.flat[hand] * (1.0 - state.hang[hand])
            direction = _hand_direction(shoulder, target, forward, state.tilt[hand], flat)
            offset = direction * self.dims.hand_centre_offset
            elbow, wrist = solve_arm_ik(
                shoulder,
                target - offset,
                self.dims.upper_arm_length,
                self.dims.forearm_length,
                self.script.swivel[i] + state.swivel_bias[hand],
                outward,
                forward,
            )
            points[f"{prefix}_shoulder"] = shoulder
            points[f"{prefix}_elbow"] = elbow
            points[f"{prefix}_wrist"] = wrist
            points[f"{prefix}_hand"] = wrist + offset
        return BodyPose(np.array([points[name] for name in KEYPOINTS]))

    def _hanging(self, shoulder: Vec, forward: Vec, outward: Vec, state: _State, hand: str) -> Vec:
        swing = state.swing if hand == "left" else -state.swing
        down = np.array([0.0, 0.0, -1.0])
        direction = np.cos(swing) * down + np.sin(swing) * forward + 0.12 * outward
        return shoulder + 0.95 * self.dims.arm_reach * _unit(direction)

    # -- plans: one closure per event that edits the state of an instant --
    def _plan(self, event: Event):
        if isinstance(event, ReachEvent):
            return self._plan_reach(event)
        return self._plan_idle(event)

    def grasp_point(self, event: ReachEvent) -> Vec:
        """Where the hand keypoint goes in the box during the dwell of ``event``."""
        cx, cy = REGION_CENTRES[event.region]
        ox, oy, oz = event.grasp_offset
        return np.array([cx + ox, cy + oy, BOX_TOP_Z + oz])

    @staticmethod
    def _lifted_via(start: Vec, goal: Vec, lift_z: float, lateral: float, hand: str) -> Vec:
        """Via point for a path along the table: lifted to ``lift_z`` and a little outwards."""
        via = _lerp(start, goal, 0.55) + _station_outward(hand) * lateral
        via[2] = max(via[2], lift_z)
        return via

    def _body_via(self, start: Vec, goal: Vec, hand: str) -> Vec:
        """Via point for a hand going to the body: beside and in front of the shoulder.

        A hand passing close to its own shoulder folds the arm completely, and the elbow of a
        fully folded arm swings wildly: the path keeps at least as far from the shoulder as
        its nearer end (never more than a forearm's length), swinging out sideways and then
        forwards as far as needed, but never over a box.
        """
        outward = _station_outward(hand)
        shoulder = self._station_shoulder(hand, self._rest_pitch)
        ends = min(np.linalg.norm(start - shoulder), np.linalg.norm(goal - shoulder))
        clearance = min(self.dims.forearm_length + self.dims.hand_centre_offset, 0.98 * ends)
        s = np.linspace(0.0, 1.0, 41)[:, None]
        base = _lerp(start, goal, 0.5) + np.array([0.0, 0.0, 0.1])
        best, best_gap = base, -np.inf
        for side in np.arange(0.06, 0.31, 0.04):
            for ahead in np.arange(0.0, 0.31, 0.03):
                via = base + outward * side + FORWARD * ahead
                control = 2.0 * via - 0.5 * (start + goal)
                path = (1 - s) ** 2 * start + 2 * s * (1 - s) * control + s * s * goal
                if (regions_of(path) >= 0).any() or path[:, 0].min() < SHARED_AREA_X[1] + 0.05:
                    continue
                gap = float(np.linalg.norm(path - shoulder, axis=1).min())
                if gap >= clearance:
                    return via
                if gap > best_gap:
                    best, best_gap = via, gap
        return best

    def _station_shoulder(self, hand: str, pitch: float) -> Vec:
        """The hand's shoulder at the station with the torso pitched forward by ``pitch``."""
        f, r, u = _torso_axes(np.pi, pitch, 0.0)
        v = self._local[f"{_PREFIX[hand]}_shoulder"]
        return self._station + v[0] * f + v[1] * r + v[2] * u

    def _wrist_goal(self, hand: str, goal: Vec, tilt: float, flat: float = 1.0) -> Vec:
        """Where the wrist goes for the hand to reach ``goal``, judged from the upright torso."""
        shoulder = self._station_shoulder(hand, 0.0)
        direction = _hand_direction(shoulder, goal, FORWARD, tilt, flat)
        return goal - direction * self.dims.hand_centre_offset

    def _lean_for(self, hand: str, wrist: Vec) -> tuple[float, float]:
        """Torso pitch and twist for a wrist goal, keeping the other hand on the table."""
        other = "left" if hand == "right" else "right"
        resting = {other: self._wrist_goal(other, self._rest[other], self._rest_tilt)}
        pitch, twist, reachable = _solve_lean(
            self._station, np.pi, self.dims, self._local, {hand: wrist}, resting
        )
        if not reachable:
            logger.warning("worker cannot reach %s even fully leaning", np.round(wrist, 2))
        return max(pitch, self._rest_pitch), twist

    def _plan_reach(self, event: ReachEvent):
        hand, rest = event.hand, self._rest[event.hand]
        grasp = self.grasp_point(event)
        lift = BOX_TOP_Z + event.via_lift
        via_out = self._lifted_via(rest, grasp, lift, event.via_lateral, hand)
        via_back = self._lifted_via(rest, grasp, lift + 0.02, 0.5 * event.via_lateral, hand)
        pitch, twist = self._lean_for(hand, self._wrist_goal(hand, grasp, GRASP_TILT))
        t_dwell = event.start_s + event.duration_s
        t_back = t_dwell + event.dwell_s

        def apply(state: _State, t: float) -> None:
            if t < t_dwell:
                s = float(minimum_jerk((t - event.start_s) / event.duration_s))
                state.targets[hand] = _bezier(rest, via_out, grasp, s)
                weight = s
            elif t < t_back:
                # Holding the part: a small dip and lift inside the box.
                u = (t - t_dwell) / event.dwell_s
                state.targets[hand] = grasp - np.array([0.0, 0.0, 0.01 * np.sin(np.pi * u)])
                weight = 1.0
            else:
                s = float(minimum_jerk((t - t_back) / event.return_s))
                state.targets[hand] = _bezier(grasp, via_back, rest, s)
                weight = 1.0 - s
            state.pitch = _lerp(self._rest_pitch, pitch, weight)
            state.twist = twist * weight
            state.swivel_bias[hand] = event.swivel_bias * weight
            state.tilt[hand] = _lerp(self._rest_tilt, GRASP_TILT, weight)

        return apply

    def _idle_goal(self, event: IdleMotion) -> Vec | None:
        """Where the moving hand goes for a hand motion (None for whole-body motions)."""
        torso, forward, right = _place_torso(self._rest_state(event.start_s), self._local)
        outward = right if event.hand == "right" else -right
        up = np.array([0.0, 0.0, 1.0])
        a = event.amplitude
        if event.kind == "scratch_head":
            return torso["head"] + outward * 0.09 + up * (0.03 + 0.04 * a) - forward * 0.02
        if event.kind == "adjust":
            # Clothing at the middle of the chest, just across the midline: near the hand's own
            # shoulder the arm would have to fold completely.
            front = torso["sternum"] + forward * (self.dims.chest_radius + 0.04)
            return front + up * (0.08 * a) - outward * 0.05
        if event.kind == "tool_reach":
            side = 1.0 if event.hand == "right" else -1.0
            x = TABLE_EDGE_X - 0.09 + 0.06 * a  # on the worker's side of the table
            return np.array([x, side * (0.40 + 0.08 * a), TABLE_Z + 0.05])
        return None

    def _plan_idle(self, event: IdleMotion):
        hand = event.hand
        goal = self._idle_goal(event)
        rest = self._rest[hand]
        # Hands going to the body point along the arm; a tool on the table is picked up flat.
        tilt, flat = (TOOL_TILT, 1.0) if event.kind == "tool_reach" else (self._rest_tilt, 0.0)
        if goal is None:
            pitch, twist = self._rest_pitch, 0.0
        else:
            pitch, twist = self._lean_for(hand, self._wrist_goal(hand, goal, tilt, flat))
        if event.kind == "lean_forward":
            pitch = self._rest_pitch + np.radians(4.0 + 6.0 * event.amplitude)
        if goal is None:
            via = None
        elif event.kind == "tool_reach":
            via = self._lifted_via(rest, goal, rest[2] + 0.08, 0.03, hand)
        else:
            via = self._body_via(rest, goal, hand)
        t_hold = event.start_s + event.rise_s
        t_fall = t_hold + event.hold_s

        def apply(state: _State, t: float) -> None:
            if t < t_hold:
                weight = float(minimum_jerk((t - event.start_s) / event.rise_s))
            elif t < t_fall:
                weight = 1.0
            else:
                weight = 1.0 - float(minimum_jerk((t - t_fall) / event.fall_s))
            state.pitch = _lerp(self._rest_pitch, pitch, weight)
            state.twist = twist * weight
            if event.kind == "shift_weight":
                # Hips move over one foot; the trunk tilts back a little to keep balance.
                shift = event.side * (0.02 + 0.03 * event.amplitude) * weight
                state.pelvis = state.pelvis + _torso_axes(state.heading, 0.0, 0.0, 0.0)[1] * shift
                state.roll = -event.side * np.radians(3.0) * weight
            if goal is not None:
                state.targets[hand] = _bezier(rest, via, goal, weight)
                state.tilt[hand] = _lerp(self._rest_tilt, tilt, weight)
                state.flat[hand] = _lerp(1.0, flat, weight)
                if t_hold <= t < t_fall and event.kind == "scratch_head":
                    wiggle = 0.012 * np.sin(2 * np.pi * 3.5 * (t - t_hold))
                    state.targets[hand] = state.targets[hand] + np.array([wiggle, 0.0, 0.0])

        return apply

    # -- truth --
    def _reach_truth(self, event: ReachEvent) -> ReachTruth:
        """Find when the hand keypoint first enters the box: 10 ms scan, then bisection."""
        index = KEYPOINT_INDEX[f"{_PREFIX[event.hand]}_hand"]

        def inside(t: float) -> bool:
            pose = self._compose(self._state_at(t))
            return in_region(pose.points[index], event.region)

        end = event.start_s + event.duration_s
        times = np.arange(event.start_s, end + 1e-9, 0.01)
        hit = next((t for t in times if inside(float(t))), None)
        if hit is None:
            logger.warning("reach at %.2f s never enters region %d", event.start_s, event.region)
            return ReachTruth(event.region, event.start_s, end, event.hand)
        lo, hi = max(event.start_s, float(hit) - 0.01), float(hit)
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if inside(mid) else (mid, hi)
        return ReachTruth(event.region, event.start_s, hi, event.hand)
