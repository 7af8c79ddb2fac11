"""Kalman tracking of the human closest point, and the robot point's velocity (eq. 12).

Consumes, per frame set, the human point of the closest pair (cell frame, metres), its
capture time and the cluster it belongs to; produces the filtered position and velocity with
their covariance. A linear Kalman filter (filterpy) with a constant-velocity model: the
process noise is that of a white-noise acceleration of standard deviation `accel_sigma`
(Costanzo et al. tune Q the same way: position and velocity driven by one acceleration
term). The filter restarts when the closest point jumps to another body part or cluster
(a jump farther than `jump_m`, a new cluster id) or after a gap in the stream, because a
velocity estimated across such a jump would be fiction.

`robot_point_velocity` is the velocity of the robot's closest point from the joint
velocities: v_R = J(q, link, p) q_dot, with the position Jacobian of the point on its link.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from common.robot_model import RobotModel

FloatArray = NDArray[np.float64]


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
        accel_sigma: float = 3.0,
        measurement_sigma: float = 0.02,
        initial_velocity_sigma: float = 1.6,
        jump_m: float = 0.25,
        max_gap_s: float = 0.5,
    ) -> None:
        self._accel_var = accel_sigma**2
        self._measurement_var = measurement_sigma**2
        self._velocity_var = initial_velocity_sigma**2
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
        x = self._filter.x.reshape(6)
        return TrackedPoint(x[:3].copy(), x[3:].copy(), self._filter.P.copy(), restarted)

    def _must_restart(self, z: FloatArray, time_s: float, cluster_id: int) -> bool:
        if self._filter is None or self._last_time is None:
            return True
        dt = time_s - self._last_time
        if not 0.0 < dt <= self._max_gap_s or cluster_id != self._cluster:
            return True
        return float(np.linalg.norm(z - self._filter.x[:3, 0])) > self._jump_m

    def _start(self, z: FloatArray) -> None:
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.concatenate([z, np.zeros(3)]).reshape(6, 1)
        kf.P = np.diag([self._measurement_var] * 3 + [self._velocity_var] * 3)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        kf.R = np.eye(3) * self._measurement_var
        self._filter = kf

    def _predict(self, dt: float) -> None:
        kf = self._filter
        kf.F = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
        q = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]) * self._accel_var
        kf.Q = np.kron(q, np.eye(3))
        kf.predict()


def robot_point_velocity(
    model: RobotModel, q: FloatArray, q_dot: FloatArray, link_index: int, point: FloatArray
) -> FloatArray:
    """Velocity (m/s) of a point rigidly attached to `link_index`, from the joint rates."""
    jacobian = model.point_jacobian(q, link_index, np.asarray(point, dtype=np.float64))
    return jacobian @ np.asarray(q_dot, dtype=np.float64)
