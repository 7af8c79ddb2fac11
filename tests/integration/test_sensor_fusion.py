"""Sensor fusion on one isolated session with the simulator and the robot bridge."""

from __future__ import annotations

import threading

import numpy as np

from common import keys
from common.messages import ClosestPoints, HumanClusters, SimTruth
from common.runtime import ServiceRuntime
from services.robot_bridge.service import RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings
from services.sensor_fusion.person_check import DEFAULT_WEIGHTS
from services.sensor_fusion.service import SensorFusion
from services.sensor_fusion.settings import SensorFusionSettings
from services.workcell_sim.service import WorkcellSim
from services.workcell_sim.settings import WorkcellSimSettings
from tests.conftest import wait_for

CELL = "sf1"


def test_people_found_and_the_closest_pair_matches_the_truth(isolated_session, tmp_path):
    session = isolated_session
    common = {"cell": CELL, "mode": "peer"}
    settings = {
        "robot_bridge": RobotBridgeSettings(**common, instance="rb"),
        "workcell_sim": WorkcellSimSettings(
            **common, instance="sim", seed=3, decoys=False, worker_delay_s=1.5
        ),
        "sensor_fusion": SensorFusionSettings(
            **common, instance="sf", background_dir=tmp_path, background_frames=10
        ),
    }
    runtimes = {name: ServiceRuntime(name, s, session=session) for name, s in settings.items()}
    nodes = [
        RobotBridge(runtimes["robot_bridge"], settings["robot_bridge"]),
        SensorFusion(runtimes["sensor_fusion"], settings["sensor_fusion"]),
        WorkcellSim(runtimes["workcell_sim"], settings["workcell_sim"]),
    ]
    truths: dict[int, SimTruth] = {}
    closest: list[ClosestPoints] = []
    humans: list[HumanClusters] = []
    probe = runtimes["sensor_fusion"]
    probe.subscribe(keys.truth(CELL), SimTruth, "probe_truth",
                    lambda t: truths.__setitem__(t.stamp_ns, t))  # fmt: skip
    probe.subscribe(keys.closest(CELL), ClosestPoints, "probe_closest", closest.append)
    probe.subscribe(keys.humans(CELL), HumanClusters, "probe_humans", humans.append)
    threads = [threading.Thread(target=n.run, daemon=True) for n in nodes]
    for thread in threads:
        thread.start()
    try:
        # The background is captured from the empty cell, saved, then people are looked for.
        wait_for(lambda: (tmp_path / CELL / "kinect.npz").exists(), 30, "background saved")
        wait_for(lambda: any(c.present for c in closest), 30, "the worker found")
        wait_for(lambda: sum(c.present for c in closest) >= 10, 30, "ten closest pairs")
        errors = []
        for message in closest:
            truth = truths.get(message.source_stamp_ns)
            if message.present and truth is not None and truth.min_distance_m is not None:
                errors.append(abs(message.distance_m - truth.min_distance_m))
        assert len(errors) >= 5 and float(np.median(errors)) < 0.06, errors
        people = [h for h in humans if h.ids]
        assert people and all(label != "not_person" for h in people for label in h.labels)
        # Once the worker has walked in to the table, the thermal camera sees them: warm points.
        wait_for(lambda: any(np.nanmax(h.temperatures_c, initial=0) > 33 for h in humans if h.ids),
                 30, "skin temperatures on the worker's points")  # fmt: skip
        if DEFAULT_WEIGHTS.exists():
            # The detector, in its own thread, confirms the worker is a person.
            wait_for(lambda: any("person" in h.labels for h in humans), 30, "a verdict")
        status = runtimes["sensor_fusion"].status()
        assert status.counters.get("published.closest", 0) >= 10
    finally:
        for runtime in runtimes.values():
            runtime.close()
        for thread in threads:
            thread.join(10)
