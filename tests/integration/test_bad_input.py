"""Bad input never crashes a service: it is dropped, counted, and the robot stays safe."""

from __future__ import annotations

import threading

import numpy as np

from common import keys
from common.codec import encode
from common.messages import RobotState
from common.runtime import ServiceRuntime
from services.robot_bridge.service import RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings
from services.workcell_sim.service import WorkcellSim
from services.workcell_sim.settings import WorkcellSimSettings
from tests.conftest import wait_for
from tests.integration.test_robot_bridge import override
from tests.message_samples import all_samples

CELL = "bad1"
GARBAGE = [b"", b"HRC1", b"\x00" * 64, b"HRC1\xff\xff\xff\xff{}", b'HRC1\x02\x00\x00\x00{}',
           "ünïcode".encode()]  # fmt: skip


def test_garbage_on_every_input_is_counted_and_survived(isolated_session):
    session = isolated_session
    rb_settings = RobotBridgeSettings(cell=CELL, instance="rb", mode="peer")
    sim_settings = WorkcellSimSettings(cell=CELL, instance="sim", mode="peer")
    rb_runtime = ServiceRuntime("robot_bridge", rb_settings, session=session)
    sim_runtime = ServiceRuntime("workcell_sim", sim_settings, session=session)
    nodes = [RobotBridge(rb_runtime, rb_settings), WorkcellSim(sim_runtime, sim_settings)]
    threads = [threading.Thread(target=n.run, daemon=True) for n in nodes]
    for thread in threads:
        thread.start()
    states: list[RobotState] = []
    rb_runtime.latest(keys.robot_state(CELL), RobotState, "probe", on_message=states.append)
    try:
        wait_for(lambda: len(states) > 5, 10, "robot states")
        for key in (keys.override(CELL), keys.robot_state(CELL)):
            for payload in GARBAGE:
                session.put(key, payload)
            # Valid messages of the wrong type, and an override of another cell.
            for sample in all_samples()[:3]:
                session.put(key, encode(sample))
        session.put(keys.override(CELL), encode(override(1, 1.0).model_copy(update={"cell": "x"})))
        # A schema-valid robot state of another robot (3 joints): the simulator ignores it.
        three = states[-1].model_copy(update={"q": np.zeros(3), "q_dot": np.zeros(3)})

        def ignored() -> bool:
            # Re-sent at every poll: the bridge's own 125 Hz states overwrite it quickly.
            session.put(keys.robot_state(CELL), encode(three))
            return sim_runtime.counters.get("robot_states_ignored") >= 1

        wait_for(ignored, 5, "the 3-joint state ignored")
        wait_for(lambda: rb_runtime.counters.get("decode_errors.override") >= len(GARBAGE) + 4,
                 5, "override decode errors counted")  # fmt: skip
        wait_for(lambda: sim_runtime.counters.get("decode_errors.robot_state") >= len(GARBAGE),
                 5, "robot state decode errors counted")  # fmt: skip
        count = len(states)
        wait_for(lambda: len(states) > count + 10, 5, "the bridge keeps publishing")
        assert all(s.applied_k == 0.0 for s in states), "garbage must never move the robot"
        assert rb_runtime.counters.get("callback_errors") == 0
        assert sim_runtime.counters.get("callback_errors") == 0
        assert all(t.is_alive() for t in threads)
        published = sim_runtime.counters.get("published.depth.kinect")
        wait_for(lambda: sim_runtime.counters.get("published.depth.kinect") > published, 5,
                 "the simulator keeps rendering")  # fmt: skip
    finally:
        sim_runtime.close()
        rb_runtime.close()
        for thread in threads:
            thread.join(10)
