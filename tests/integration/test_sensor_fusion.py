"""Sensor fusion on one isolated session with the simulator and the robot bridge."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np
import pytest

from common import keys
from common.messages import ClosestPoints, DepthFrame, HumanClusters, RobotState, SimTruth
from common.robot_model import sia5d
from common.runtime import ServiceRuntime
from services.robot_bridge.service import RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings
from services.sensor_fusion import service as fusion_service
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
            # Empty long enough for both backgrounds on a loaded machine (a camera fitted
            # after the worker came in waits for them to leave).
            **common,
            instance="sim",
            seed=3,
            decoys=False,
            worker_delay_s=3.0,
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

    def send(self, cameras: tuple[str, ...], *, worker: bool = False, stamp_ns: int | None = None,
             depth: Callable[[np.ndarray], np.ndarray] | None = None) -> None:  # fmt: skip
        """One frame per camera, stamped now (or `stamp_ns`), `depth` applied to each."""
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        if worker:
            # From 10 s into its episode the worker stands at the table.
            self._occupied_frames += 1
            frames = self.occupied.step(10.0 + self._occupied_frames / 30, self.robot)
        else:
            frames = self.world.step(stamp / 1e9, self.robot)
        for camera in cameras:
            pub = self._pubs.get(camera) or self._pubs.setdefault(
                camera, self._runtime.publisher(keys.depth(CELL, camera), f"t_{camera}")
            )
            image = frames.depth_mm.get(camera, frames.depth_mm["kinect"])
            image = image if depth is None else depth(image)
            pub.put(DepthFrame(cell=CELL, seq=pub.next_seq(), stamp_ns=stamp, source_stamp_ns=stamp,
                               camera=camera, depth_mm=image))  # fmt: skip
        self.last_stamp_ns = stamp


@dataclass
class _FusionBench:
    """Sensor fusion and a robot bridge on one session, fed by `_Cameras`."""

    fusion: ServiceRuntime
    settings: SensorFusionSettings
    cameras: _Cameras
    closest: list[ClosestPoints]
    node: SensorFusion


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
        yield _FusionBench(runtimes[1], fusion_settings, cameras, closest, nodes[1])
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
        # The log line comes just before the camera is added: wait for the status to say so.
        wait_for(lambda: fusion.status().details["pipeline_cameras"] == "kinect,realsense", 5,
                 "the RealSense in the pipeline")  # fmt: skip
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


def _kinect_running(bench: _FusionBench) -> None:
    bench.cameras.announce("kinect")
    wait_for(lambda: bench.cameras.send(("kinect",)) or len(bench.closest) >= 3, 20,
             "pairs from kinect")  # fmt: skip


@pytest.mark.parametrize("how", ["covered (no reading)", "read in 0.1 mm"])
def test_a_blind_camera_is_no_empty_cell(isolated_session, tmp_path, how):
    def blind(depth: np.ndarray) -> np.ndarray:
        if how.startswith("covered"):
            return np.zeros_like(depth)
        return np.minimum(depth.astype(np.uint32) * 10, 65535).astype(np.uint16)

    with _fusion_bench(isolated_session, tmp_path) as bench:
        _kinect_running(bench)
        counters = bench.fusion.counters
        # An empty view of the cell would say "nobody"; a view without its background says
        # the camera no longer sees: nothing is published (the FIS stops the robot).
        blind_from = bench.cameras.last_stamp_ns
        wait_for(lambda: bench.cameras.send(("kinect",), depth=blind) or counters.snapshot().get(
            "frame_sets_camera_blind", 0) >= 5, 20, "blind frame sets counted")  # fmt: skip
        blind_until = bench.cameras.last_stamp_ns
        assert not [c for c in bench.closest if blind_from < c.source_stamp_ns <= blind_until]
        # Seeing again, it vouches for the cell again.
        wait_for(lambda: bench.cameras.send(("kinect",)) or bench.closest[-1].source_stamp_ns
                 > blind_until, 10, "pairs again")  # fmt: skip


def test_one_frame_stamped_ahead_does_not_silence_fusion(isolated_session, tmp_path, caplog):
    with _fusion_bench(isolated_session, tmp_path) as bench:
        _kinect_running(bench)
        counters = bench.fusion.counters

        def stateless() -> int:
            return counters.snapshot().get("frame_sets_without_robot_state", 0)

        # Frames are latest-value: one sent before fusion took the frame stamped ahead would
        # replace it, and fusion would never see the step. So the frame before is taken
        # first, and nothing more is sent until that one is (no robot state is that new, so
        # it gives no pair).
        last, before = bench.cameras.last_stamp_ns, stateless()
        wait_for(lambda: bench.closest[-1].source_stamp_ns >= last or stateless() > before, 10,
                 "the frame before taken")  # fmt: skip
        before = stateless()
        bench.cameras.send(("kinect",), stamp_ns=time.time_ns() + 3600 * 10**9)
        wait_for(lambda: stateless() > before, 10, "the frame stamped ahead taken")
        wait_for(lambda: bench.cameras.send(("kinect",)) or counters.snapshot().get(
            "frame_sets_after_clock_step", 0) >= 1, 10, "the clock step seen")  # fmt: skip
        after = bench.cameras.last_stamp_ns
        wait_for(lambda: bench.cameras.send(("kinect",)) or bench.closest[-1].source_stamp_ns
                 > after, 10, "pairs after the clock step")  # fmt: skip
        assert "a clock step" in caplog.text


def test_a_stray_frame_without_camera_info_is_forgotten(isolated_session, tmp_path):
    with _fusion_bench(isolated_session, tmp_path) as bench:
        _kinect_running(bench)
        bench.cameras.send(("kinect_old",))  # one sample of a camera nobody announced
        stray = bench.cameras.last_stamp_ns
        counters = bench.fusion.counters
        wait_for(lambda: bench.cameras.send(("kinect",)) or counters.snapshot().get(
            "frame_sets_without_camera_info", 0) >= 1, 10, "the stray frame held")  # fmt: skip
        # Held for STALE_CAMERA_S (its info might be on its way), then forgotten.
        wait_for(lambda: bench.cameras.send(("kinect",)) or bench.closest[-1].source_stamp_ns
                 > stray + 0.5e9, 10, "pairs again")  # fmt: skip


@pytest.mark.parametrize("how", ["a truncated file", "a folder that cannot be made"])
def test_a_background_that_cannot_be_read_or_saved_is_captured_and_used(
    isolated_session, tmp_path, caplog, how
):
    if how == "a truncated file":
        (tmp_path / CELL).mkdir()
        (tmp_path / CELL / "kinect.npz").write_bytes(b"PK\x03\x04 cut short")
    else:
        (tmp_path / CELL).write_text("a file where the folder of the models goes")
    with _fusion_bench(isolated_session, tmp_path) as bench:
        _kinect_running(bench)
        assert bench.fusion.status().details["pipeline_cameras"] == "kinect"
    expected = "capturing a new background" if how == "a truncated file" else "not saved"
    assert expected in caplog.text


def _robot_state(stamp_ns: int, q: np.ndarray, q_dot: np.ndarray) -> RobotState:
    model = sia5d()
    centres, radii, links = model.link_spheres(q)
    return RobotState(
        cell=CELL, seq=1, stamp_ns=stamp_ns, source_stamp_ns=stamp_ns, q=q, q_dot=q_dot,
        tcp_pose=model.tcp_pose(q), link_spheres=np.column_stack([centres, radii]),
        sphere_link=links.astype(np.int16), link_names=model.link_names, applied_k=1.0,
        k_override=1.0, k_watchdog=1.0, mode="full", override_age_s=0.01,
        override_source_stamp_ns=None, overrides_rejected=0, task_time_s=0.0, cycle=0,
        clock="realtime", stop_time_s=0.3, rise_rate_per_s=2.0,
        control_period_s=0.008, watchdog_timeout_s=0.1,
    )  # fmt: skip


def test_the_closest_pair_is_to_the_robot_at_the_capture(isolated_session, tmp_path):
    settings = SensorFusionSettings(cell=CELL, mode="peer", instance="sf",
                                    background_dir=tmp_path, detector=False)  # fmt: skip
    runtime = ServiceRuntime("sensor_fusion", settings, session=isolated_session)
    try:
        fusion = SensorFusion(runtime, settings)
        q, q_dot = np.array([0.3, 0.5, 0.0, -0.8, 0.0, 0.4, 0.0]), np.full(7, 1.0)
        state = _robot_state(10**9, q, q_dot)
        # The state 40 ms before the frames: the spheres are where the robot was by then.
        q_at, spheres = fusion._robot_at(state, 10**9 + 40_000_000)
        np.testing.assert_allclose(q_at, q + 0.04 * q_dot)
        centres, radii, _ = sia5d().link_spheres(q + 0.04 * q_dot)
        np.testing.assert_allclose(spheres, np.column_stack([centres, radii]), atol=1e-9)
        assert np.max(np.linalg.norm(spheres[:, :3] - state.link_spheres[:, :3], axis=1)) > 0.03
        # At the capture: the state as it is.
        q_now, spheres_now = fusion._robot_at(state, 10**9)
        assert q_now is state.q or np.array_equal(q_now, q)
        np.testing.assert_array_equal(spheres_now, state.link_spheres)
        # The state's own radii count (a payload, padding), not the model's.
        larger = state.link_spheres + np.array([0.0, 0.0, 0.0, 0.1])
        padded = state.model_copy(update={"link_spheres": larger})
        np.testing.assert_allclose(fusion._robot_at(padded, 10**9 + 40_000_000)[1][:, 3],
                                   radii + 0.1)  # fmt: skip
        # A tool frame 0.2 m beyond the model's (another controller's TCP): the spheres the
        # state sends, not the model's moved 0.2 m off along with it.
        offset = np.eye(4)
        offset[2, 3] = 0.2
        tool = state.model_copy(update={"tcp_pose": state.tcp_pose @ offset})
        _, spheres_tool = fusion._robot_at(tool, 10**9 + 40_000_000)
        np.testing.assert_array_equal(spheres_tool, state.link_spheres)
        assert runtime.counters.snapshot()["robot_states_unlike_model"] == 1
    finally:
        runtime.close()


def test_a_camera_whose_info_changes_while_in_use_stops_the_closest_pairs(
    isolated_session, tmp_path, caplog
):
    with _fusion_bench(isolated_session, tmp_path) as bench:
        _kinect_running(bench)
        counters, cameras = bench.fusion.counters, bench.cameras
        # The same info again changes nothing; a pose moved 5 cm is another calibration.
        cameras.announce("kinect")
        again = cameras.last_stamp_ns
        wait_for(lambda: cameras.send(("kinect",)) or bench.closest[-1].source_stamp_ns > again,
                 10, "pairs after the same info")  # fmt: skip
        spec = cameras.specs["kinect"]
        moved = camera_info(CELL, spec, 2, time.time_ns())
        pose = np.array(moved.pose_cell_from_camera)
        pose[0, 3] += 0.05
        publisher = bench.fusion.publisher(keys.camera_info(CELL, "kinect"), "t_moved")
        publisher.put(moved.model_copy(update={"pose_cell_from_camera": pose}))
        wait_for(lambda: cameras.send(("kinect",)) or counters.snapshot().get(
            "frame_sets_camera_info_changed", 0) >= 3, 10, "the change refused")  # fmt: skip
        changed_from = cameras.last_stamp_ns
        wait_for(lambda: cameras.send(("kinect",)) or counters.snapshot().get(
            "frame_sets_camera_info_changed", 0) >= 6, 10, "still refused")  # fmt: skip
        assert not [c for c in bench.closest if c.source_stamp_ns > changed_from]
        assert any("changed while in use" in note for note in bench.fusion.status().notes)
        assert "camera info of kinect changed while in use" in caplog.text


def test_frames_unlike_their_camera_info_give_no_closest_pair(isolated_session, tmp_path):
    with _fusion_bench(isolated_session, tmp_path) as bench:
        _kinect_running(bench)
        counters, cameras = bench.fusion.counters, bench.cameras
        half = cameras.last_stamp_ns
        wait_for(lambda: cameras.send(("kinect",), depth=lambda d: d[::2, ::2].copy()) or
                 counters.snapshot().get("frame_sets_wrong_shape", 0) >= 3, 10,
                 "misshapen frames refused")  # fmt: skip
        assert not [c for c in bench.closest if c.source_stamp_ns > half]
        # The background is kept: frames of the right shape give pairs again at once.
        resume = cameras.last_stamp_ns
        wait_for(lambda: cameras.send(("kinect",)) or bench.closest[-1].source_stamp_ns > resume,
                 10, "pairs again")  # fmt: skip
        assert counters.snapshot().get("frame_sets_background_deferred", 0) == 0


def test_the_robot_is_left_out_of_the_background_it_is_fitted_with(isolated_session, tmp_path):
    """The pixels on the robot (its state's spheres) are no background: the saved model
    marks them hidden, and the status says how many are."""
    with _fusion_bench(isolated_session, tmp_path) as bench:
        _kinect_running(bench)
        hidden_px = bench.fusion.status().details["background_hidden_px"]
    saved = BackgroundModel.load(tmp_path / CELL / "kinect.npz", camera_id="kinect")
    assert hidden_px == int(saved.hidden.sum()) > 500


def test_what_is_learned_of_the_background_is_saved(isolated_session, tmp_path, monkeypatch):
    """Once the pipeline learns the background of pixels the robot hid, the model is saved
    (in a thread of its own, at most every 10 s: here at once)."""
    monkeypatch.setattr(fusion_service, "SAVE_LEARNED_S", 0.0)
    path = tmp_path / CELL / "kinect.npz"
    with _fusion_bench(isolated_session, tmp_path) as bench:
        _kinect_running(bench)  # no frame is sent after this: the work loop waits
        node = bench.node
        camera = node._pipeline.cameras["kinect"]
        hidden = np.flatnonzero(camera.background.hidden)
        learned = camera.background.learn(hidden, np.full((3, len(hidden)), 2000, np.uint16))
        node._pipeline.cameras["kinect"] = replace(camera, background=learned)
        node._keep_learned(len(hidden))
        node._save_learned()
        assert bench.fusion.counters.get("background_pixels_learned") == len(hidden)
        assert bench.fusion.status().details["background_hidden_px"] == 0
        wait_for(lambda: BackgroundModel.load(path, camera_id="kinect").learned.sum()
                 == len(hidden), 5, "the learned background saved")  # fmt: skip
