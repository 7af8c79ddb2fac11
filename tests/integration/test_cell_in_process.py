"""Every service of the cell on one isolated in-process zenoh session (no network)."""

from __future__ import annotations

import threading
import time
from collections import defaultdict

import numpy as np
import pytest

from common import keys
from common.codec import decode
from common.messages import CameraInfo, DepthFrame, RobotState, SimTruth, ThermalFrame
from common.runtime import ServiceRuntime, query_status
from services.robot_bridge.service import RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings
from services.workcell_sim.service import WorkcellSim
from services.workcell_sim.settings import WorkcellSimSettings
from tests.conftest import wait_for
from tests.integration.test_robot_bridge import OverrideSource

CELL = "it1"


class Probe:
    """Counts and keeps the newest sample of each stream."""

    def __init__(self, session) -> None:
        self.count: dict[str, int] = defaultdict(int)
        self.latest: dict[str, object] = {}
        self.states: list[RobotState] = []
        self._subs = [
            session.declare_subscriber(keys.all_depth(CELL), self._on(DepthFrame)),
            session.declare_subscriber(keys.all_thermal(CELL), self._on(ThermalFrame)),
            session.declare_subscriber(keys.robot_state(CELL), self._on(RobotState)),
            session.declare_subscriber(keys.truth(CELL), self._on(SimTruth)),
        ]

    def _on(self, model):
        def callback(sample) -> None:
            message = decode(model, sample.payload.to_bytes())
            name = str(sample.key_expr)
            self.count[name] += 1
            self.latest[name] = message
            if isinstance(message, RobotState):
                self.states.append(message)

        return callback


def _start(node, runtime) -> threading.Thread:
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    return thread


@pytest.fixture
def cell(isolated_session):
    session = isolated_session
    rb_settings = RobotBridgeSettings(cell=CELL, instance="rb0", mode="peer")
    sim_settings = WorkcellSimSettings(cell=CELL, instance="sim0", mode="peer", seed=3)
    rb_runtime = ServiceRuntime("robot_bridge", rb_settings, session=session)
    sim_runtime = ServiceRuntime("workcell_sim", sim_settings, session=session)
    probe = Probe(session)
    threads = [
        _start(RobotBridge(rb_runtime, rb_settings), rb_runtime),
        _start(WorkcellSim(sim_runtime, sim_settings), sim_runtime),
    ]
    yield session, probe
    for runtime in (sim_runtime, rb_runtime):
        runtime.close()
    for thread in threads:
        thread.join(10)


def test_frames_state_and_truth_flow(cell):
    session, probe = cell
    depth, thermal = keys.depth(CELL, "kinect"), keys.thermal(CELL, "thermal")
    wait_for(lambda: probe.count[depth] >= 3 and probe.count[thermal] >= 3, 20, "frames")
    assert probe.count[keys.depth(CELL, "realsense")] >= 1
    wait_for(lambda: probe.count[keys.robot_state(CELL)] >= 10, 5, "robot states")
    wait_for(lambda: probe.count[keys.truth(CELL)] >= 3, 10, "truth")
    frame = probe.latest[depth]
    assert frame.depth_mm.shape == (424, 512) and frame.depth_mm.max() > 0
    heat = probe.latest[thermal].temperature_c
    assert 18 < float(np.median(heat)) < 30
    infos = [decode(CameraInfo, r.ok.payload.to_bytes())
             for r in session.get(keys.all_camera_info(CELL), timeout=2) if r.ok]  # fmt: skip
    assert {i.camera for i in infos} == {"kinect", "realsense", "thermal"}
    services = {s.service for s in query_status(session, CELL)}
    assert services == {"robot_bridge", "workcell_sim"}


def test_robot_moves_with_overrides_and_stops_when_the_source_dies(cell):
    session, probe = cell
    state_key = keys.robot_state(CELL)
    wait_for(lambda: state_key in probe.latest, 10, "robot state")
    assert probe.latest[state_key].applied_k == 0.0
    source = OverrideSource(session, k=1.0)
    wait_for(lambda: probe.latest[state_key].applied_k == 1.0, 10, "full speed")
    source.stop()
    killed_ns = time.time_ns()
    wait_for(lambda: probe.latest[state_key].k_watchdog == 0.0, 2, "watchdog")
    states = list(probe.states)
    # The trip is the first state after the last one the watchdog let through: a source
    # that stalled just before it was stopped (the simulator renders in this interpreter)
    # may have tripped it already.
    index = 1 + max(i for i, s in enumerate(states) if s.k_watchdog == 1.0)
    tripped = states[index]
    # Tripped at the first control step after the last override aged past the 100 ms timeout.
    step_s = (tripped.stamp_ns - states[index - 1].stamp_ns) / 1e9
    assert tripped.override_age_s <= 0.1 + step_s + 0.001
    assert tripped.stamp_ns - killed_ns < (0.1 + 0.02 + step_s + 0.05) * 1e9
    wait_for(lambda: probe.latest[state_key].applied_k == 0.0, 2, "stopped")
