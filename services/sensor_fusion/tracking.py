"""Kalman tracking of the human closest point, and the robot point's velocity (eq. 12).

Consumes, per frame set, the human point of the closest pair (cell frame, metres), its
capture time and the cluster it belongs to; produces the filtered position and velocity with
their covariance. A linear Kalman filter (filterpy), the three axes independent. Its motion
model is constant acceleration by default: the state holds the acceleration too, driven by a
white-noise jerk of standard deviation `jerk_sigma`. The constant-velocity model (the state
stops at the velocity, driven by a white-noise acceleration of standard deviation
`accel_sigma`, as Costanzo et al. tune Q) lags a reach: on the UE ADL fingertips its speed
falls short of the true one by up to 1.4 m/s, the constant-acceleration model's by up to
0.8 m/s (`benchmarks/bench_tracking_lag.py`). A velocity that lags makes S too short for the
frames of the lag, so the faster model is the default; the price is twice the speed noise
while the hand holds still, which raises S a little through v_H and alpha. The filter
restarts when the closest point jumps to another body part or cluster (a jump farther than
`jump_m`, a new cluster id) or after a gap in the stream, because a velocity estimated
across such a jump would be fiction.

`robot_point_velocity` is the velocity of the robot's closest point from the joint
velocities: v_R = J(q, link, p) q_dot, with the position Jacobian of the point on its link;
`sphere_approach_speeds` that of every link sphere towards its nearest human point, and
`robot_motion` both with each sphere's gap beyond the closest pair: what the safety FIS
bounds the robot's travel towards the person with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from common.robot_model import RobotModel
from services.sensor_fusion.closest import ClosestPair

FloatArray = NDArray[np.float64]


MotionModel = Literal["constant_velocity", "constant_acceleration"]
_AXES = np.eye(3)


@dataclass(frozen=True)
class TrackedPoint:
    position: FloatArray
    velocity: FloatArray
    covariance: FloatArray  # 6x6, state (x, y, z, vx, vy, vz)
    restarted: bool


class ClosestPointTracker:
    def __init__(
        self,
        *,
        motion_model: MotionModel = "constant_acceleration",
        jerk_sigma: float = 50.0,
        accel_sigma: float = 3.0,
        measurement_sigma: float = 0.02,
        initial_velocity_sigma: float = 1.6,
        initial_accel_sigma: float = 10.0,
        jump_m: float = 0.25,
        max_gap_s: float = 0.5,
    ) -> None:
        if motion_model not in get_args(MotionModel):
            raise ValueError(f"motion_model {motion_model!r}: one of {get_args(MotionModel)}")
        self._order = 3 if motion_model == "constant_acceleration" else 2
        # The white noise drives the state's highest derivative: jerk, or acceleration.
        self._noise_var = (jerk_sigma if self._order == 3 else accel_sigma) ** 2
        self._measurement_var = measurement_sigma**2
        self._initial_var = [measurement_sigma**2, initial_velocity_sigma**2,
                             initial_accel_sigma**2][: self._order]  # fmt: skip
        self._jump_m = jump_m
        self._max_gap_s = max_gap_s
        self._filter: KalmanFilter | None = None
        self._last_time: float | None = None
        self._cluster: int | None = None

    def reset(self) -> None:
        self._filter = None

    def update(self, point: FloatArray, time_s: float, cluster_id: int) -> TrackedPoint:
        z = np.asarray(point, dtype=np.float64).reshape(3)
        if self._must_restart(z, time_s, cluster_id):
            self._start(z)
            restarted = True
        else:
            self._predict(time_s - self._last_time)
            self._filter.update(z)
            restarted = False
        self._last_time, self._cluster = time_s, cluster_id
        x = self._filter.x.reshape(-1)
        return TrackedPoint(x[:3].copy(), x[3:6].copy(), self._filter.P[:6, :6].copy(), restarted)

    def _must_restart(self, z: FloatArray, time_s: float, cluster_id: int) -> bool:
        if self._filter is None or self._last_time is None:
            return True
        dt = time_s - self._last_time
        if not 0.0 < dt <= self._max_gap_s or cluster_id != self._cluster:
            return True
        return float(np.linalg.norm(z - self._filter.x[:3, 0])) > self._jump_m

    def _start(self, z: FloatArray) -> None:
        n = 3 * self._order
        kf = KalmanFilter(dim_x=n, dim_z=3)
        kf.x = np.concatenate([z, np.zeros(n - 3)]).reshape(n, 1)
        kf.P = np.kron(np.diag(self._initial_var), _AXES)
        kf.H = np.hstack([_AXES, np.zeros((3, n - 3))])
        kf.R = _AXES * self._measurement_var
        self._filter = kf

    def _predict(self, dt: float) -> None:
        kf = self._filter
        kf.F = np.kron(_taylor_transition(self._order, dt), _AXES)
        # The white noise is a highest derivative held constant over the step.
        gain = np.array([dt ** (self._order - i) / math.factorial(self._order - i)
                         for i in range(self._order)])  # fmt: skip
        kf.Q = np.kron(np.outer(gain, gain) * self._noise_var, _AXES)
        kf.predict()


def _taylor_transition(order: int, dt: float) -> FloatArray:
    """One axis's state (position, velocity[, acceleration]) moved on by dt."""
    transition = np.zeros((order, order))
    for i in range(order):
        for j in range(i, order):
            transition[i, j] = dt ** (j - i) / math.factorial(j - i)
    return transition


def robot_point_velocity(
    model: RobotModel, q: FloatArray, q_dot: FloatArray, link_index: int, point: FloatArray
) -> FloatArray:
    """Velocity (m/s) of a point rigidly attached to `link_index`, from the joint rates."""
    jacobian = model.point_jacobian(q, link_index, np.asarray(point, dtype=np.float64))
    return jacobian @ np.asarray(q_dot, dtype=np.float64)


def sphere_approach_speeds(
    model: RobotModel,
    q: FloatArray,
    q_dot: FloatArray,
    spheres: FloatArray,
    sphere_link: NDArray[np.integer],
    targets: FloatArray,
) -> FloatArray:
    """Each link sphere's approach speed (m/s) towards its target point (N, 3): its centre's
    velocity from the joint rates on the line from the centre to the target. A sphere's
    distance to a point depends on its centre alone, so this is how fast that gap closes."""
    centres = np.asarray(spheres, dtype=np.float64)[:, :3]
    velocities = model.point_jacobian(q, np.asarray(sphere_link), centres) @ np.asarray(
        q_dot, dtype=np.float64
    )
    lines = np.asarray(targets, dtype=np.float64) - centres
    norms = np.linalg.norm(lines, axis=1)
    # A target at a centre has no line: any direction may be the approach.
    along = np.einsum("ij,ij->i", velocities, lines) / np.where(norms > 1e-12, norms, 1.0)
    return np.where(norms > 1e-12, along, np.linalg.norm(velocities, axis=1))


@dataclass(frozen=True)
class RobotMotion:
    """The robot's motion at a closest pair."""

    point_velocity: FloatArray  # (3,) m/s, of the robot's closest point
    sphere_gaps: FloatArray  # (N,) m, how much farther each sphere is than the pair, >= 0
    sphere_approach: FloatArray  # (N,) m/s, each sphere's approach to its nearest point


def robot_motion(
    model: RobotModel,
    q: FloatArray,
    q_dot: FloatArray,
    spheres: FloatArray,
    sphere_link: NDArray[np.integer],
    pair: ClosestPair,
) -> RobotMotion:
    """The robot's motion at `pair`, from its joint positions and rates and its link spheres
    (N, 4) as they were when the pair was found."""
    velocity = robot_point_velocity(model, q, q_dot, pair.link_index, pair.robot_point)
    approach = sphere_approach_speeds(model, q, q_dot, spheres, sphere_link, pair.sphere_nearest)
    return RobotMotion(velocity, np.maximum(pair.sphere_gaps - pair.distance_m, 0.0), approach)
