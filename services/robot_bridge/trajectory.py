"""Cyclic pre-programmed robot task with speed-override time scaling.

The task is a closed loop of joint waypoints joined by quintic segments that start and end with
zero velocity and acceleration, optionally dwelling at a waypoint.  It is parameterised by the
nominal time ``tau``; the speed override ``k`` only changes how fast ``tau`` advances
(``tau_{h+1} = tau_h + k * Tc``), so the geometric path is the same for every override profile
and the joint velocity is ``k * dq/dtau``.  (Changing k is therefore not jerk-limited here: the
governor's rate limits on k are what keep the motion smooth.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.robot_model import RobotModel, sia5d

FloatArray = NDArray[np.float64]

# Peak of ds/du for the quintic s(u) = 10u^3 - 15u^4 + 6u^5 (reached at u = 1/2).
QUINTIC_PEAK_RATE = 1.875


@dataclass(frozen=True, eq=False)
class JointWaypoint:
    """A joint configuration to pass through, held for ``dwell_s`` nominal seconds on arrival."""

    q: FloatArray
    dwell_s: float = 0.0

    def __post_init__(self) -> None:
        q = np.array(self.q, dtype=np.float64)
        if q.ndim != 1 or not np.all(np.isfinite(q)):
            raise ValueError(f"waypoint q must be a finite 1-D array, got {self.q!r}")
        if not (math.isfinite(self.dwell_s) and self.dwell_s >= 0.0):
            raise ValueError(f"dwell_s must be finite and >= 0, got {self.dwell_s}")
        q.setflags(write=False)
        object.__setattr__(self, "q", q)


def _quintic(u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """s, ds/du, d2s/du2 of the rest-to-rest quintic on u in [0, 1]."""
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


class CyclicTask:
    """Closed loop through ``waypoints``; segment i runs from waypoint i to i + 1 (mod N).

    One period is, for each waypoint in turn, its dwell followed by the segment leaving it; the
    cycle starts at waypoint 0 (tau = 0) and the last segment returns to it.
    """

    def __init__(
        self,
        waypoints: Sequence[JointWaypoint],
        segment_durations: Sequence[float],
        *,
        model: RobotModel | None = None,
    ) -> None:
        _validate(waypoints, segment_durations, model)
        self._waypoints = tuple(waypoints)
        # Dwells become zero-motion pieces so one quintic evaluation covers the whole cycle.
        starts, durations, q_from, q_to = [], [], [], []
        t = 0.0
        arrivals = []
        for i, (waypoint, duration) in enumerate(zip(waypoints, segment_durations, strict=True)):
            arrivals.append(t)
            following = waypoints[(i + 1) % len(waypoints)].q
            for piece_duration, target in ((waypoint.dwell_s, waypoint.q), (duration, following)):
                if piece_duration > 0.0:
                    starts.append(t)
                    durations.append(float(piece_duration))
                    q_from.append(waypoint.q)
                    q_to.append(target)
                    t += piece_duration
        self._starts = np.array(starts)
        self._durations = np.array(durations)
        self._q_from = np.array(q_from)
        self._delta = np.array(q_to) - self._q_from
        self._arrivals = np.array(arrivals)
        self._period = t

    @property
    def period(self) -> float:
        """Nominal duration of one cycle (s of tau)."""
        return self._period

    @property
    def waypoints(self) -> tuple[JointWaypoint, ...]:
        return self._waypoints

    @property
    def n_joints(self) -> int:
        return self._q_from.shape[1]

    @property
    def waypoint_times(self) -> FloatArray:
        """Nominal arrival time of each waypoint within a cycle (waypoint 0 at 0)."""
        return self._arrivals.copy()

    def cycle_index(self, tau: float) -> int:
        """Number of completed cycles at nominal time ``tau``."""
        return math.floor(tau / self._period)

    def evaluate(self, tau: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Joint position and dq/dtau at nominal time(s) ``tau``, shapes (..., n_joints)."""
        q, dq, _ = self.evaluate_with_acceleration(tau)
        return q, dq

    def evaluate_with_acceleration(
        self, tau: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Joint position, dq/dtau and d2q/dtau2 at nominal time(s) ``tau``."""
        phase = np.mod(np.asarray(tau, dtype=np.float64), self._period)
        piece = np.clip(np.searchsorted(self._starts, phase, side="right") - 1, 0, None)
        duration = self._durations[piece]
        u = np.clip((phase - self._starts[piece]) / duration, 0.0, 1.0)
        s, ds, dds = _quintic(u)
        delta = self._delta[piece]
        q = self._q_from[piece] + delta * s[..., None]
        dq = delta * (ds / duration)[..., None]
        ddq = delta * (dds / duration**2)[..., None]
        return q, dq, ddq

    def peak_joint_rate(self) -> FloatArray:
        """Largest |dq/dtau| of each joint over the cycle (i.e. the joint speed at k = 1)."""
        rates = np.abs(self._delta) * QUINTIC_PEAK_RATE / self._durations[:, None]
        return rates.max(axis=0)


def _validate(
    waypoints: Sequence[JointWaypoint],
    segment_durations: Sequence[float],
    model: RobotModel | None,
) -> None:
    if len(waypoints) < 2:
        raise ValueError("a cyclic task needs at least two waypoints")
    if len(segment_durations) != len(waypoints):
        raise ValueError(
            f"need one segment duration per waypoint (the last segment closes the loop): "
            f"got {len(segment_durations)} durations for {len(waypoints)} waypoints"
        )
    for i, duration in enumerate(segment_durations):
        if not (math.isfinite(duration) and duration > 0.0):
            raise ValueError(f"segment {i} duration must be finite and > 0, got {duration}")
    n = len(waypoints[0].q)
    for i, waypoint in enumerate(waypoints):
        if len(waypoint.q) != n:
            raise ValueError(f"waypoint {i} has {len(waypoint.q)} joints, waypoint 0 has {n}")
    if model is None:
        return
    if n != model.n_joints:
        raise ValueError(f"waypoints have {n} joints, robot {model.name!r} has {model.n_joints}")
    for i, waypoint in enumerate(waypoints):
        outside = (waypoint.q < model.lower_limits) | (waypoint.q > model.upper_limits)
        if np.any(outside):
            names = [model.joint_names[j] for j in np.flatnonzero(outside)]
            raise ValueError(f"waypoint {i} is outside the limits of joints {names}")
    for i, duration in enumerate(segment_durations):
        delta = waypoints[(i + 1) % len(waypoints)].q - waypoints[i].q
        too_fast = np.abs(delta) * QUINTIC_PEAK_RATE / duration > model.velocity_limits
        if np.any(too_fast):
            names = [model.joint_names[j] for j in np.flatnonzero(too_fast)]
            raise ValueError(f"segment {i} exceeds the velocity limits of joints {names} at k = 1")


class TimeScaler:
    """Nominal task time advanced by the applied speed scale: tau += k * dt."""

    def __init__(self, tau0: float = 0.0) -> None:
        if not math.isfinite(tau0):
            raise ValueError("tau0 must be finite")
        self._tau = float(tau0)

    @property
    def tau(self) -> float:
        return self._tau

    def advance(self, k: float, dt: float) -> float:
        """Advance by one control period ``dt`` at scale ``k`` in [0, 1]; returns the new tau."""
        if not (math.isfinite(k) and 0.0 <= k <= 1.0):
            raise ValueError(f"speed scale must lie in [0, 1], got {k}")
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        self._tau += k * dt
        return self._tau


# Two-lane pick-and-place for an SIA5D mounted on the cell table (base at the origin, table top
# z = 0).  Parts come from a feeder lane on each side of the robot (TCP at x 0.20, y +-0.40) and
# go into the open parts boxes of the shared area that the worker at x ~ 1.15 reaches into
# (0.16 x 0.20 x 0.08 m, centred at x 0.45 / 0.70, y -0.30 / 0.00 / 0.30): lane +y -> box
# (0.45, 0.00), lane -y -> box (0.45, -0.30).  Each pick is approached straight down from 9 cm
# above and left on a rising diagonal towards its box; the gripper closes / opens during the
# 0.3 s dwells.  The tool points straight down except over the (0.45, -0.30) box, which is near
# the edge of the reach with a vertical tool (arm ~97 % stretched), so there it leans 15 deg
# outward.  The arm stays elbow-up in the vertical plane through the TCP (joints e, r, t at 0).
# Joint values from an offline numerical IK, rounded to 3 decimals; TCP (x, y, z) in metres in
# the cell frame noted per waypoint.  Along the whole cycle every link sphere from link_l on stays
# >= 0.09 m above the table and >= 0.05 m from the box walls, and the peak joint speed at k = 1 is
# 46 % of the limit (joint s, last segment).
_SIA5D_WAYPOINTS = (
    # above the +y feeder lane: (0.20, 0.40, 0.22)
    ((1.107, 0.517, 0.0, -0.224, 0.0, -0.83, 0.0), 0.0),
    # pick from the +y lane, gripper closes during the dwell: (0.20, 0.40, 0.13)
    ((1.107, 0.712, 0.0, -0.235, 0.0, -0.625, 0.0), 0.3),
    # place over the opening of box (0.45, 0.00), gripper opens in the dwell: (0.45, 0.00, 0.25)
    ((0.0, 0.474, 0.0, -0.179, 0.0, -0.916, 0.0), 0.3),
    # above the -y feeder lane: (0.20, -0.40, 0.22)
    ((-1.107, 0.517, 0.0, -0.224, 0.0, -0.83, 0.0), 0.0),
    # pick from the -y lane: (0.20, -0.40, 0.13)
    ((-1.107, 0.712, 0.0, -0.235, 0.0, -0.625, 0.0), 0.3),
    # place over the opening of box (0.45, -0.30), tool tilted 15 deg: (0.45, -0.30, 0.25)
    ((-0.588, 0.685, 0.0, 0.19, 0.0, -0.81, 0.0), 0.3),
)
_SIA5D_SEGMENT_DURATIONS = (0.6, 1.3, 1.3, 0.6, 0.7, 2.0)


def default_sia5d_task(model: RobotModel | None = None) -> CyclicTask:
    """The demo cell's two-lane pick-and-place cycle for the SIA5D (period 7.7 s at k = 1).

    The waypoints are validated against ``model`` (default: :func:`common.robot_model.sia5d`).
    """
    waypoints = [JointWaypoint(np.array(q), dwell) for q, dwell in _SIA5D_WAYPOINTS]
    return CyclicTask(waypoints, _SIA5D_SEGMENT_DURATIONS, model=model or sia5d())
