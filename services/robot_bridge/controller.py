"""Controller adapters: the bridge's only view of the robot controller.

The interface mirrors what an industrial controller offers a safety-rated supervisor: a speed
override register (0..1 of the programmed speed) and a joint-state read-out, with the robot
running its own pre-programmed task.  The bridge writes the already governed scale; it never
commands positions.  :class:`SimulatedController` runs a :class:`CyclicTask`; an adapter for a
real controller only has to implement :class:`ControllerAdapter`.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from common.robot_model import RobotModel
from services.robot_bridge.trajectory import CyclicTask, TimeScaler

FloatArray = NDArray[np.float64]


@runtime_checkable
class ControllerAdapter(Protocol):
    """A robot controller executing its task under a speed override."""

    def write_speed_override(self, k: float) -> None:
        """Set the override register to ``k`` in [0, 1]."""
        ...

    def read_joint_state(self) -> tuple[FloatArray, FloatArray]:
        """Current joint positions and velocities (rad, rad/s)."""
        ...

    def step(self, dt: float) -> None:
        """Advance by one control period of ``dt`` seconds (a real adapter waits for or
        synchronises with the controller's own cycle here)."""
        ...

    @property
    def tcp(self) -> FloatArray:
        """Tool pose in the cell frame (4x4)."""
        ...

    @property
    def cycle_count(self) -> int:
        """Number of completed task cycles."""
        ...


class SimulatedController:
    """Executes a cyclic task; the override register scales the progress of nominal time.

    The register starts at 0, so the simulated robot stands still until the bridge writes a
    scale.  The register takes the governed value as is: rate limiting is the governor's job.
    """

    def __init__(self, model: RobotModel, task: CyclicTask, *, tau0: float = 0.0) -> None:
        if task.n_joints != model.n_joints:
            raise ValueError(
                f"task has {task.n_joints} joints, robot {model.name!r} has {model.n_joints}"
            )
        self._model = model
        self._task = task
        self._scaler = TimeScaler(tau0)
        self._k = 0.0
        self._q, _ = task.evaluate(tau0)
        self._q_dot = np.zeros(model.n_joints)

    @property
    def model(self) -> RobotModel:
        return self._model

    @property
    def task(self) -> CyclicTask:
        return self._task

    @property
    def speed_override(self) -> float:
        """The register's current value."""
        return self._k

    @property
    def tau(self) -> float:
        """Nominal task time reached."""
        return self._scaler.tau

    def write_speed_override(self, k: float) -> None:
        if not (math.isfinite(k) and 0.0 <= k <= 1.0):
            raise ValueError(f"speed override must lie in [0, 1], got {k}")
        self._k = float(k)

    def read_joint_state(self) -> tuple[FloatArray, FloatArray]:
        return self._q.copy(), self._q_dot.copy()

    def step(self, dt: float) -> None:
        tau = self._scaler.advance(self._k, dt)
        self._q, dq_dtau = self._task.evaluate(tau)
        self._q_dot = self._k * dq_dtau

    @property
    def tcp(self) -> FloatArray:
        return self._model.tcp_pose(self._q)

    @property
    def cycle_count(self) -> int:
        return self._task.cycle_index(self._scaler.tau)
