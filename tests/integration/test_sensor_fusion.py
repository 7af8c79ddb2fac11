"""Sensor fusion on one isolated session with the simulator and the robot bridge."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import pytest

from common import keys
from common.messages import ClosestPoints, DepthFrame, HumanClusters, SimTruth
from common.robot_model import sia5d
from common.runtime import ServiceRuntime
from services.robot_bridge.service import RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings
from services.sensor_fusion.person_check import DEFAULT_WEIGHTS
from services.sensor_fusion.segmentation import BackgroundModel, foreground_mask
from services.sensor_fusion.service import SensorFusion
from services.sensor_fusion.settings import SensorFusionSettings
from services.workcell_sim.motion import ProceduralEpisodes
from services.workcell_sim.service import WorkcellSim, camera_info
from services.workcell_sim.settings import WorkcellSimSettings
from services.workcell_sim.world import Workcell
from tests.conftest import wait_for
from tools.simcell import robot_geometry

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


class _Cameras:
    """Publishes the empty cell's depth frames (or, with `worker`, the cell with a worker at
    the table) and camera info, as the simulator would, for the cameras the test chooses,
    stamped now (rendering paces them)."""

    def __init__(self, runtime: ServiceRuntime) -> None:
        self.world = Workcell(None, seed=3)
        self.occupied = Workcell(ProceduralEpisodes(3), seed=3)
        self._occupied_frames = 0
        self.specs = {s.camera_id: s for s in self.world.rig if s.kind == "depth"}
        self.robot = robot_geometry(sia5d(), np.zeros(7))
        self._runtime = runtime
        self._pubs = {c: runtime.publisher(keys.depth(CELL, c), f"t_{c}") for c in self.specs}
        self._info = {
            c: runtime.publisher(keys.camera_info(CELL, c), f"ti_{c}") for c in self.specs
        }
        self.last_stamp_ns = 0

    def announce(self, camera: str) -> None:
        self._info[camera].put(camera_info(CELL, self.specs[camera], 1, time.time_ns()))

    def send(self, cameras: tuple[str, ...], *, worker: bool = False) -> None:
        stamp = time.time_ns()
        if worker:
            # From 10 s into its episode the worker stands at the table.
            self._occupied_frames += 1
            frames = self.occupied.step(10.0 + self._occupied_frames / 30, self.robot)
        else:
            frames = self.world.step(stamp / 1e9, self.robot)
        for camera in cameras:
            pub = self._pubs[camera]
            pub.put(DepthFrame(cell=CELL, seq=pub.next_seq(), stamp_ns=stamp, source_stamp_ns=stamp,
                               camera=camera, depth_mm=frames.depth_mm[camera]))  # fmt: skip
        self.last_stamp_ns = stamp


@dataclass
class _FusionBench:
    """Sensor fusion and a robot bridge on one session, fed by `_Cameras`."""

    fusion: ServiceRuntime
    settings: SensorFusionSettings
    cameras: _Cameras
    closest: list[ClosestPoints]


@contextmanager
def _fusion_bench(session, tmp_path) -> Iterator[_FusionBench]:
    common = {"cell": CELL, "mode": "peer"}
    bridge_settings = RobotBridgeSettings(**common, instance="rb")
    fusion_settings = SensorFusionSettings(**common, instance="sf", background_dir=tmp_path,
                                           background_frames=5, detector=False)  # fmt: skip
    runtimes = [ServiceRuntime("robot_bridge", bridge_settings, session=session),
                ServiceRuntime("sensor_fusion", fusion_settings, session=session)]  # fmt: skip
    nodes = [RobotBridge(runtimes[0], bridge_settings), SensorFusion(runtimes[1], fusion_settings)]
    closest: list[ClosestPoints] = []
    runtimes[1].subscribe(keys.closest(CELL), ClosestPoints, "probe_closest", closest.append)
    cameras = _Cameras(runtimes[1])
    threads = [threading.Thread(target=n.run, daemon=True) for n in nodes]
    for thread in threads:
        thread.start()
    try:
        yield _FusionBench(runtimes[1], fusion_settings, cameras, closest)
    finally:
        for runtime in runtimes:
            runtime.close()
        for thread in threads:
            thread.join(10)


def test_a_silent_depth_camera_stops_the_closest_pairs_and_a_late_one_joins(
    isolated_session, tmp_path, caplog
):
    caplog.set_level(logging.INFO, logger="services.sensor_fusion.service")
    with _fusion_bench(isolated_session, tmp_path) as bench:
        cameras, closest, fusion = bench.cameras, bench.closest, bench.fusion
        # Kinect alone: its background, then a closest pair (nobody there) per frame set.
        cameras.announce("kinect")
        wait_for(lambda: cameras.send(("kinect",)) or len(closest) >= 3, 20, "pairs from kinect")
        # The RealSense is announced but sends nothing yet: nothing is published, and the
        # status says which camera holds the robot stopped.
        cameras.announce("realsense")
        announced_at = cameras.last_stamp_ns
        wait_for(lambda: cameras.send(("kinect",)) or "no frame yet from realsense" in caplog.text,
                 20, "the log naming the camera that sent nothing")  # fmt: skip
        assert any("no frame yet from realsense" in note for note in fusion.status().notes)
        assert not [c for c in closest if c.source_stamp_ns > announced_at]
        # Its frames come: captured, then taken into the pipeline.
        both = ("kinect", "realsense")
        wait_for(lambda: cameras.send(both) or "camera realsense joins" in caplog.text, 20,
                 "the late camera joining")  # fmt: skip
        joined_ns = cameras.last_stamp_ns
        assert fusion.status().details["pipeline_cameras"] == "kinect,realsense"
        wait_for(lambda: cameras.send(both) or any(c.source_stamp_ns > joined_ns for c in closest),
                 10, "pairs from both cameras")  # fmt: skip
        # Kinect goes silent: once the RealSense's frames are past waiting for it, sets are
        # incomplete and no closest pair is published (the safety FIS then stops the robot).
        silent_from = cameras.last_stamp_ns
        counters = fusion.counters
        incomplete = counters.snapshot().get("frame_sets_incomplete", 0)
        wait_for(lambda: cameras.send(("realsense",)) or counters.snapshot().get(
            "frame_sets_incomplete", 0) >= incomplete + 5, 20, "incomplete frame sets")  # fmt: skip
        assert not [c for c in closest if c.source_stamp_ns > silent_from]


@pytest.mark.parametrize("how", ["up late", "model lost on a restart"])
def test_a_background_fitted_on_the_live_cell_waits_for_it_to_be_empty(
    isolated_session, tmp_path, caplog, how
):
    caplog.set_level(logging.INFO, logger="services.sensor_fusion.service")
    with _fusion_bench(isolated_session, tmp_path) as bench:
        cameras, closest, fusion = bench.cameras, bench.closest, bench.fusion
        counters, needed = fusion.counters, bench.settings.background_frames
        both = ("kinect", "realsense")
        if how == "model lost on a restart":
            # The kinect's model from an earlier start is on disk, the RealSense's is not
            # (models are loaded on the first frame set, none has come yet).
            empty = [cameras.world.step(i / 30, cameras.robot).depth_mm["kinect"]
                     for i in range(needed)]  # fmt: skip
            (tmp_path / CELL).mkdir()
            BackgroundModel.fit(empty, "kinect").save(tmp_path / CELL / "kinect.npz")
        cameras.announce("kinect")
        if how == "up late":
            wait_for(lambda: cameras.send(("kinect",)) or len(closest) >= 3, 20,
                     "pairs from kinect")  # fmt: skip
            wait_for(lambda: cameras.send(("kinect",), worker=True) or closest[-1].present, 20,
                     "the worker seen by kinect")  # fmt: skip
        # The RealSense's background would be fitted while the worker is in the cell: it is
        # put off, for many more frame sets than a background needs; nothing is published.
        cameras.announce("realsense")
        announced_at = cameras.last_stamp_ns
        wait_for(lambda: cameras.send(both, worker=True) or counters.snapshot().get(
            "frame_sets_background_deferred", 0) >= 3 * needed, 30,
            "backgrounds put off")  # fmt: skip
        occupied_until = cameras.last_stamp_ns
        assert not (tmp_path / CELL / "realsense.npz").exists()
        assert "camera realsense joins" not in caplog.text
        assert not [c for c in closest if announced_at < c.source_stamp_ns <= occupied_until]
        notes = fusion.status().notes
        assert any(
            note.startswith("background of realsense deferred: ")
            and "person candidate(s) seen by kinect" in note
            for note in notes
        ), notes
        # Once the worker has left, the background is fitted on the empty cell.
        wait_for(lambda: cameras.send(both) or "camera realsense joins" in caplog.text, 20,
                 "the RealSense joining")  # fmt: skip
        wait_for(lambda: cameras.send(both) or any(c.source_stamp_ns > occupied_until
                 for c in closest), 10, "pairs from both cameras")  # fmt: skip
        assert all(not c.present for c in closest if c.source_stamp_ns > occupied_until)
        # The RealSense's model is the empty cell's: the worker stands out against it.
        model = BackgroundModel.load(tmp_path / CELL / "realsense.npz", camera_id="realsense")
        worker_view = cameras.occupied.step(12.0, cameras.robot).depth_mm["realsense"]
        assert foreground_mask(worker_view, model).sum() > 500
