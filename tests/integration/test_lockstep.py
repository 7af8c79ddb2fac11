"""Lockstep: the simulator waits for the robot bridge (and the override) at every step, so a
closed-loop run is the same for the same seed."""

from __future__ import annotations

import hashlib
import threading

import numpy as np

from common import keys
from common.codec import decode, encode
from common.messages import DepthFrame, RobotState, SimTruth, SpeedOverride
from common.runtime import ServiceRuntime
from common.session import open_session
from services.robot_bridge.service import RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings
from services.safety_fis.service import SafetyFis
from services.safety_fis.settings import SafetyFisSettings
from services.sensor_fusion.service import SensorFusion
from services.sensor_fusion.settings import SensorFusionSettings
from services.workcell_sim.service import WorkcellSim
from services.workcell_sim.settings import WorkcellSimSettings
from tests.conftest import wait_for

CELL = "ls1"
STEPS = 45


def _override_from_frame(frame: DepthFrame, seq: int) -> SpeedOverride:
    # A stand-in safety input: k rises and falls with the frame number, stamped by the frame.
    k = 0.5 + 0.5 * np.sin(seq / 7.0)
    return SpeedOverride(
        cell=CELL, seq=seq, stamp_ns=frame.stamp_ns, source_stamp_ns=frame.source_stamp_ns,
        k=float(k), separation_m=1.0, warning_m=2.0, distance_m=3.0, alpha=1.0, v_h=1.6,
        v_r=0.5, t_r=0.1, t_s=0.3, b=0.07, c=0.2, z_s=0.1, z_r=0.02, mode="constant",
    )  # fmt: skip


def run_lockstep(seed: int) -> tuple[str, list[float], int]:
    session = open_session(None)
    rb_settings = RobotBridgeSettings(cell=CELL, instance="rb", mode="peer", clock="lockstep")
    sim_settings = WorkcellSimSettings(
        cell=CELL, instance="sim", mode="peer", clock="lockstep", seed=seed, max_steps=STEPS,
        lockstep_await_override=True, worker_delay_s=0.0,
    )  # fmt: skip
    rb_runtime = ServiceRuntime("robot_bridge", rb_settings, session=session)
    sim_runtime = ServiceRuntime("workcell_sim", sim_settings, session=session)
    digest = hashlib.sha256()
    distances: list[float] = []
    states: list[RobotState] = []
    override_pub = session.declare_publisher(keys.override(CELL))
    seq = [0]

    def on_depth(sample) -> None:
        frame = decode(DepthFrame, sample.payload.to_bytes())
        seq[0] += 1
        override_pub.put(encode(_override_from_frame(frame, seq[0])))

    def on_truth(sample) -> None:
        truth = decode(SimTruth, sample.payload.to_bytes())
        digest.update(truth.keypoints.tobytes())
        distances.append(truth.min_distance_m or -1.0)

    subs = [
        session.declare_subscriber(keys.depth(CELL, "kinect"), on_depth),
        session.declare_subscriber(keys.truth(CELL), on_truth),
        session.declare_subscriber(
            keys.robot_state(CELL),
            lambda s: states.append(decode(RobotState, s.payload.to_bytes())),
        ),
    ]
    bridge = RobotBridge(rb_runtime, rb_settings)
    sim = WorkcellSim(sim_runtime, sim_settings)
    rb_thread = threading.Thread(target=bridge.run, daemon=True)
    rb_thread.start()
    sim.run()  # returns after max_steps
    timeouts = sim_runtime.counters.get("lockstep_timeouts")
    # One robot state per tick and one truth per frame set; let the last callbacks land.
    wait_for(lambda: len(states) >= STEPS and len(distances) >= STEPS, 5, "last samples")
    # Callbacks of different streams may run on different threads: order states by stamp (a
    # tick sent again on a slow answer is answered again, with the same state).
    for state in sorted({s.stamp_ns: s for s in states}.values(), key=lambda s: s.stamp_ns):
        digest.update(state.stamp_ns.to_bytes(8, "little") + state.q.tobytes())
    moved = max(float(np.abs(s.q - states[0].q).max()) for s in states)
    assert moved > 0.01, "the robot should move under the overrides"
    for sub in subs:
        sub.undeclare()
    sim_runtime.close()
    rb_runtime.close()
    rb_thread.join(5)
    session.close()
    return digest.hexdigest(), distances, timeouts


def test_lockstep_is_deterministic_for_a_seed_and_the_robot_moves():
    first, distances_1, timeouts = run_lockstep(seed=5)
    second, distances_2, _ = run_lockstep(seed=5)
    assert timeouts == 0
    assert len(distances_1) == STEPS
    assert first == second
    assert distances_1 == distances_2
    other, _, _ = run_lockstep(seed=6)
    assert other != first


def test_a_tick_lost_before_the_bridge_listens_is_sent_again():
    session = open_session(None)
    sim_settings = WorkcellSimSettings(
        cell=CELL, instance="sim", mode="peer", clock="lockstep", seed=3, max_steps=3,
        worker_delay_s=0.0,
    )  # fmt: skip
    rb_settings = RobotBridgeSettings(cell=CELL, instance="rb", mode="peer", clock="lockstep")
    with (
        ServiceRuntime("workcell_sim", sim_settings, session=session) as sim_runtime,
        ServiceRuntime("robot_bridge", rb_settings, session=session) as rb_runtime,
    ):
        sim = WorkcellSim(sim_runtime, sim_settings)
        sim_thread = threading.Thread(target=sim.run, daemon=True)
        sim_thread.start()
        # The first tick goes out to nobody; the bridge comes up while it is awaited.
        wait_for(lambda: sim_runtime.counters.get("published.sim_clock") >= 1, 10, "first tick")
        bridge = RobotBridge(rb_runtime, rb_settings)
        rb_thread = threading.Thread(target=bridge.run, daemon=True)
        rb_thread.start()
        sim_thread.join(30)
        assert not sim_thread.is_alive()
        assert sim_runtime.counters.get("lockstep_resent_ticks") >= 1
        assert sim_runtime.counters.get("lockstep_timeouts") == 0
    rb_thread.join(5)
    session.close()


def test_in_lockstep_no_frame_is_dropped_on_congestion_and_in_realtime_none_waits():
    """A lockstep frame set dropped on congestion would hold the loop until its timeout (its
    override is awaited); in realtime a late frame is better dropped than waited for."""
    session = open_session(None)
    for clock, blocks in (("lockstep", True), ("realtime", False)):
        settings = WorkcellSimSettings(cell=CELL, instance=f"sim-{clock}", mode="peer",
                                       clock=clock, seed=3)  # fmt: skip
        with ServiceRuntime("workcell_sim", settings, session=session) as runtime:
            sim = WorkcellSim(runtime, settings)
            frames = [*sim._depth_pubs.values(), *sim._thermal_pubs.values()]
            assert len(frames) == 3 and all(p.blocks == blocks for p in frames)
            assert not sim._truth_pub.blocks
    session.close()


def test_in_lockstep_no_closest_pair_or_override_is_dropped_and_in_realtime_none_waits(
    tmp_path,
):
    """The simulator awaits each frame set's override, and the FIS makes it from the frame
    set's closest pair: either dropped on congestion would hold the loop until its timeout."""
    session = open_session(None)
    for clock, blocks in (("lockstep", True), ("realtime", False)):
        fusion_settings = SensorFusionSettings(cell=CELL, instance=f"sf-{clock}", mode="peer",
                                               clock=clock, background_dir=tmp_path,
                                               detector=False)  # fmt: skip
        with ServiceRuntime("sensor_fusion", fusion_settings, session=session) as runtime:
            fusion = SensorFusion(runtime, fusion_settings)
            assert fusion._closest_pub.blocks == blocks
            assert not fusion._humans_pub.blocks  # the predictor's input, not awaited
        fis_settings = SafetyFisSettings(cell=CELL, instance=f"fis-{clock}", mode="peer",
                                         clock=clock)  # fmt: skip
        with ServiceRuntime("safety_fis", fis_settings, session=session) as runtime:
            assert SafetyFis(runtime, fis_settings)._override_pub.blocks == blocks
    session.close()
