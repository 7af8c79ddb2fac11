"""Every service as its own process over loopback, started by its contract command."""

from __future__ import annotations

import signal
import sys
import time
from collections import defaultdict

import pytest

from common import keys
from common.codec import decode
from common.messages import ClosestPoints, DepthFrame, RobotState, SimTruth, ThermalFrame
from common.runtime import query_status
from tests.conftest import REPO, wait_for

pytestmark = pytest.mark.e2e


class Counter:
    def __init__(self, session, cell: str) -> None:
        self.count: dict[str, int] = defaultdict(int)
        self.states: list[RobotState] = []
        self.truth: SimTruth | None = None
        self._subs = [
            session.declare_subscriber(keys.all_depth(cell), self._frames(DepthFrame)),
            session.declare_subscriber(keys.all_thermal(cell), self._frames(ThermalFrame)),
            session.declare_subscriber(keys.robot_state(cell), self._on_state),
            session.declare_subscriber(keys.truth(cell), self._on_truth),
            session.declare_subscriber(keys.closest(cell), self._on_closest),
        ]
        self.present_closest = 0

    def _frames(self, model):
        def callback(sample) -> None:
            decode(model, sample.payload.to_bytes())
            self.count[str(sample.key_expr)] += 1

        return callback

    def _on_state(self, sample) -> None:
        self.states.append(decode(RobotState, sample.payload.to_bytes()))

    def _on_closest(self, sample) -> None:
        self.present_closest += decode(ClosestPoints, sample.payload.to_bytes()).present

    def _on_truth(self, sample) -> None:
        self.truth = decode(SimTruth, sample.payload.to_bytes())


def test_cell_as_processes_and_the_watchdog_stop(secure_cell):
    cell = secure_cell
    cell.start_service("robot_bridge")
    # The worker walks in after 20 s: sensor fusion starts about 2 s after the simulator
    # and, on a loaded machine, fits its second camera's background well after its first.
    cell.start_service("workcell_sim", "--seed", "2", "--worker-delay-s", "20")
    cell.start_service("sensor_fusion", "--background-dir", str(cell.tmp / "background"))
    observer = cell.session("observer")
    counter = Counter(observer, cell.cell)
    wait_for(lambda: all(counter.count[keys.depth(cell.cell, c)] >= 5
                         for c in ("kinect", "realsense")), 60, "depth frames")  # fmt: skip
    wait_for(lambda: counter.count[keys.thermal(cell.cell, "thermal")] >= 5, 10, "thermal")
    wait_for(lambda: counter.truth is not None and len(counter.states) > 50, 10, "truth, state")
    wait_for(lambda: counter.present_closest > 3, 60, "the worker found by sensor fusion")
    statuses = {s.service: s for s in query_status(observer, cell.cell)}
    assert {"robot_bridge", "workcell_sim", "sensor_fusion"} <= set(statuses)
    assert statuses["workcell_sim"].counters["published.depth.kinect"] >= 5
    assert counter.states[-1].applied_k == 0.0, "no override source yet: the robot must stand"

    # A separate override-source process with the safety identity drives the robot...
    password = cell.credentials.password_file("safety_fis")
    argv = [sys.executable, str(REPO / "tests" / "e2e" / "override_source.py"), cell.endpoint,
            cell.cell, "safety_fis", str(password), "1.0"]  # fmt: skip
    cell.start("override_source", argv)
    wait_for(lambda: counter.states[-1].applied_k == 1.0, 20, "robot at full speed")
    assert counter.states[-1].mode == "full"

    # ...and killing it stops the robot: the watchdog within its timeout, then braking.
    cell.stop("override_source", signal.SIGKILL)
    killed_ns = time.time_ns()
    wait_for(lambda: counter.states[-1].applied_k == 0.0, 3, "robot stopped")
    after = [s for s in counter.states if s.stamp_ns >= killed_ns]
    # The trip is the first state after the last one the watchdog let through (a source
    # that stalled just before the kill may have tripped it already).
    index = 1 + max(i for i, s in enumerate(counter.states) if s.k_watchdog == 1.0)
    first_zero = counter.states[index]
    # The watchdog trips at the first control step after the last override aged 100 ms:
    # within one step interval (8 ms nominal, longer on a loaded machine) of the timeout.
    step_s = (first_zero.stamp_ns - counter.states[index - 1].stamp_ns) / 1e9
    assert first_zero.override_age_s <= 0.1 + step_s + 0.001, (first_zero.override_age_s, step_s)
    # The source published every 20 ms: the last override was at most that old at the kill.
    assert first_zero.stamp_ns - killed_ns <= (0.1 + 0.02 + step_s + 0.03) * 1e9
    stopped = next(s for s in after if s.applied_k == 0.0)
    # Braking from full speed takes T_S (0.3 s) of the bridge's control periods, counted by
    # the states' seq: on a loaded machine periods run late, never fewer.
    assert stopped.seq - first_zero.seq <= round(0.3 / 0.008) + 2, (first_zero, stopped)
    assert stopped.stamp_ns - first_zero.stamp_ns <= 1.0e9
    assert max(abs(counter.states[-1].q_dot)) == 0.0

    observer.close()
    for service in ("workcell_sim", "sensor_fusion", "robot_bridge"):
        assert cell.stop(service) == 0, cell.log(service)
