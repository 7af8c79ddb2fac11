"""The safety FIS on an isolated in-process session with the real robot bridge: closest-point
messages the test publishes drive the robot's applied k."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from common import keys
from common.codec import encode
from common.messages import ClosestPoints, RegionPrediction, RobotState, SpeedOverride
from common.regions import region_bounds
from common.robot_model import sia5d
from common.runtime import ServiceRuntime
from services.robot_bridge.service import RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings
from services.safety_fis.monitor import horizon_s
from services.safety_fis.service import SafetyFis
from services.safety_fis.settings import SafetyFisSettings
from tests.conftest import wait_for

CELL = "fis1"


def closest(seq: int, distance: float | None, approach_m_s: float = 0.0) -> ClosestPoints:
    now = time.time_ns()
    present = distance is not None
    d = distance if present else 0.0
    return ClosestPoints(
        cell=CELL, seq=seq, stamp_ns=now, source_stamp_ns=now, present=present,
        human_point=(d, 0.0, 0.6), robot_point=(0.0, 0.0, 0.6), distance_m=d, link_index=3,
        cluster_id=1, human_temperature_c=34.0, tracked_point=(d, 0.0, 0.6),
        tracked_velocity=np.array([-approach_m_s, 0.0, 0.0]),
        tracked_covariance=np.eye(6) * 0.01,  # a track settled: 0.1 m/s
        robot_point_velocity=np.zeros(3), robot_applied_k=1.0 if present else None,
        robot_state_stamp_ns=now if present else None,
        sphere_gaps_m=np.zeros(int(present)), sphere_approach_m_s=np.zeros(int(present)),
    )  # fmt: skip


@pytest.fixture
def cell(isolated_session):
    runtimes, threads = [], []
    for name, settings, node_type in (
        ("robot_bridge", RobotBridgeSettings(cell=CELL, instance="rb", mode="peer"), RobotBridge),
        ("safety_fis", SafetyFisSettings(cell=CELL, instance="fis", mode="peer"), SafetyFis),
    ):
        runtime = ServiceRuntime(name, settings, session=isolated_session)
        node = node_type(runtime, settings)
        thread = threading.Thread(target=node.run, daemon=True)
        thread.start()
        runtimes.append(runtime)
        threads.append(thread)
    overrides: list[SpeedOverride] = []
    states: list[RobotState] = []
    probe = runtimes[0]
    probe.subscribe(keys.override(CELL), SpeedOverride, "probe_override", overrides.append)
    probe.subscribe(keys.robot_state(CELL), RobotState, "probe_state", states.append)
    publisher = isolated_session.declare_publisher(keys.closest(CELL))
    yield publisher, overrides, states, runtimes[1]
    for runtime in runtimes:
        runtime.close()
    for thread in threads:
        thread.join(5)


class ClosestSource:
    """Publishes a closest-point message at 30 Hz, like sensor fusion, until stopped."""

    def __init__(self, publisher, distance: float | None) -> None:
        self.distance = distance
        self._publisher = publisher
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq = 0
        while not self._stop.wait(1 / 30):
            seq += 1
            self._publisher.put(encode(closest(seq, self.distance)))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2)


def past_the_start_hold(publisher, overrides) -> None:
    """Nobody in view until the FIS's hold at start (it may be a restart) is over."""
    source = ClosestSource(publisher, None)
    try:
        wait_for(lambda: overrides and overrides[-1].reason == "no person in view",
                 what="the hold at start over")  # fmt: skip
    finally:
        source.stop()


def test_the_override_follows_the_separation_and_fails_safe(cell):
    publisher, overrides, states, _ = cell
    # No perception yet: the FIS still speaks, with k = 0 and the reason.
    first = wait_for(lambda: overrides[-1] if overrides else None, what="an override")
    assert first.k == 0.0 and first.mode == "fail_safe"
    source = ClosestSource(publisher, None)  # nobody in view: full speed
    try:
        wait_for(lambda: states and states[-1].applied_k > 0.99, what="full speed")
        source.distance = 0.3  # a person inside S: stop
        wait_for(lambda: states[-1].applied_k == 0.0, what="a stop")
        stop = next(o for o in reversed(overrides) if o.distance_m == pytest.approx(0.3))
        assert stop.k == 0.0 and stop.separation_m > 0.3 and stop.mode == "fis"
        source.distance = 0.6  # between S and nu*S: reduced speed
        reduced = wait_for(
            lambda: next((o for o in reversed(overrides) if o.distance_m == pytest.approx(0.6)),
                         None), what="a reduced override")  # fmt: skip
        assert 0.0 < reduced.k < 1.0 and reduced.separation_m < 0.6 < reduced.warning_m
        wait_for(lambda: 0.0 < states[-1].applied_k < 1.0, what="reduced speed")
    finally:
        source.stop()
    # Perception goes quiet: the closest point goes stale, k = 0 with the reason.
    wait_for(lambda: overrides[-1].reason.startswith("closest point"), what="a stale stop")
    assert overrides[-1].k == 0.0 and overrides[-1].mode == "fail_safe"
    wait_for(lambda: states[-1].applied_k == 0.0, what="the robot stopped")


def test_a_predicted_reach_into_the_robots_path_stops_it(cell, isolated_session):
    publisher, overrides, states, _ = cell
    predictions = isolated_session.declare_publisher(keys.region_prediction(CELL))
    source = ClosestSource(publisher, 1.6)  # the worker stands well clear
    try:
        wait_for(lambda: states and states[-1].applied_k > 0.99, what="full speed")
        now = time.time_ns()
        # The hand is predicted to reach into box 1, beside the robot's path to its feeder.
        lower, upper = (tuple(map(float, corner[1])) for corner in region_bounds())
        predictions.put(encode(RegionPrediction(
            cell=CELL, seq=1, stamp_ns=now, source_stamp_ns=now, labels=(-1, 0, 1, 2, 3, 4, 5),
            probabilities=np.array([0.1, 0.0, 0.9, 0.0, 0.0, 0.0, 0.0]), region=1,
            region_closest_to_robot=1, region_lower_m=lower, region_upper_m=upper,
        )))  # fmt: skip
        slowed = wait_for(
            lambda: next((o for o in reversed(overrides) if "region 1" in o.reason), None),
            what="an override for the predicted reach",
        )
        assert slowed.k < 1.0 and slowed.distance_m == pytest.approx(1.6)
        # The prediction ages out (0.3 s): the override is the distance's alone again.
        wait_for(lambda: overrides[-1].k == 1.0 and "region" not in overrides[-1].reason,
                 what="the prediction expired")  # fmt: skip
    finally:
        source.stop()


def test_the_reaction_time_counts_decisions_on_measurements_not_fail_safe_stops(cell):
    publisher, _, states, fis_runtime = cell

    def details():
        return fis_runtime.status().details

    wait_for(lambda: states and states[-1].override_source_stamp_ns is not None,
             what="a fail-safe stop applied")  # fmt: skip
    source = ClosestSource(publisher, 1.5)
    try:
        # Read while measurements still come: after them, the stale stop adds its sample.
        p99 = wait_for(lambda: details()["reaction_time_p99_s"], timeout_s=10.0,
                       what="ten measured reaction times")  # fmt: skip
    finally:
        source.stop()
    # A measurement is in force until the next one (1/30 s later) is applied: the reaction
    # time is that interval plus the loop's latency, under T_R in process.
    assert 1 / 30 - 0.005 < p99 < 0.15
    # Perception goes silent: the last measurement gives way to a stop (one more sample);
    # the stops themselves, stamped when made, add none.
    wait_for(lambda: details()["reason"].startswith("closest point"), what="a stale stop")
    wait_for(lambda: states[-1].applied_k == 0.0, what="the robot stopped")
    samples = details()["reaction_time_samples"]
    decided = fis_runtime.counters.get("decisions.fail_safe")
    wait_for(lambda: fis_runtime.counters.get("decisions.fail_safe") > decided + 20,
             what="twenty more stops")  # fmt: skip
    assert details()["reaction_time_samples"] == samples


def test_a_late_measurement_never_replaces_a_newer_one(cell):
    publisher, overrides, _, fis_runtime = cell
    past_the_start_hold(publisher, overrides)
    newer = closest(1, 0.95)
    # A slower replica's measurement of the frame before, nobody near: k would rise.
    late = closest(2, 3.0).model_copy(
        update={"source_stamp_ns": newer.source_stamp_ns - 33_000_000}
    )
    publisher.put(encode(newer))
    wait_for(lambda: any(o.source_stamp_ns == newer.source_stamp_ns for o in overrides), 5,
             "an override on the newer measurement")  # fmt: skip
    publisher.put(encode(late))
    counters = fis_runtime.counters
    wait_for(lambda: counters.snapshot().get("out_of_order.closest", 0) == 1, 5, "the late one")
    decided = {o.source_stamp_ns for o in overrides}
    assert late.source_stamp_ns not in decided


def test_a_fis_restarted_into_a_running_cell_holds_the_robot_before_it_lets_it_go(
    cell, isolated_session
):
    """A restarted (or added) FIS cannot know whom the process before held the robot for:
    it holds for a lost person's time first, with the reason."""
    publisher, overrides, states, _ = cell
    wait_for(lambda: states and states[-1].override_age_s is not None, what="an override held")
    settings = SafetyFisSettings(cell=CELL, instance="fis2", mode="peer")
    runtime = ServiceRuntime("safety_fis", settings, session=isolated_session)
    restarted = SafetyFis(runtime, settings)
    thread = threading.Thread(target=restarted.run, daemon=True)
    thread.start()
    source = ClosestSource(publisher, None)  # nobody in view

    def decided():  # fis2's overrides on measurements
        return [o for o in overrides if o.source == "fis2" and o.distance_m is None
                and not o.reason.startswith("no closest-point")]  # fmt: skip

    try:
        first = wait_for(lambda: decided()[0] if decided() else None, what="fis2 deciding")
        assert first.k == 0.0 and first.reason.startswith("starting: held for 1.0 s")
        wait_for(lambda: decided()[-1].k == 1.0, 10, "fis2 at full speed after the hold")
        held = [o for o in decided() if o.reason.startswith("starting")]
        assert held[-1].stamp_ns - held[0].stamp_ns >= 0.9e9
    finally:
        source.stop()
        runtime.close()
        thread.join(5)


def test_replicas_measurements_of_one_capture_are_all_decided_on(cell):
    """Two sensor fusion replicas measure one capture: one sees a person 0.3 m away, the
    other (just restarted, say) nobody, and arrives last. The robot is stopped all the same."""
    publisher, overrides, _, fis_runtime = cell
    past_the_start_hold(publisher, overrides)
    person = closest(1, 0.3)
    nobody = closest(2, None).model_copy(update={"source_stamp_ns": person.source_stamp_ns})
    publisher.put(encode(person))
    publisher.put(encode(nobody))
    counters = fis_runtime.counters
    wait_for(lambda: counters.snapshot().get("same_capture.closest", 0) == 1, 5, "the tie")
    capture = person.source_stamp_ns
    on_it = wait_for(lambda: [o for o in overrides if o.source_stamp_ns == capture], 5,
                     "a decision on the capture")  # fmt: skip
    assert all(o.k == 0.0 for o in on_it), [(o.k, o.reason) for o in on_it]


def test_more_measurements_of_one_capture_than_a_group_holds_stop_the_robot(cell):
    """Eight copies of a far measurement fill the group (a link duplicating); a replica that
    sees the person at 0.3 m arrives ninth, a far one tenth: the near one is not lost."""
    publisher, overrides, _, fis_runtime = cell
    past_the_start_hold(publisher, overrides)
    far = closest(1, 3.0)
    capture = far.source_stamp_ns
    near = closest(9, 0.3).model_copy(update={"source_stamp_ns": capture})
    for seq in range(1, 9):
        publisher.put(encode(far.model_copy(update={"seq": seq})))
    publisher.put(encode(near))
    publisher.put(encode(far.model_copy(update={"seq": 10})))
    counters = fis_runtime.counters
    wait_for(lambda: counters.snapshot().get("same_capture.closest", 0) == 9, 5, "the group")
    assert counters.snapshot()["same_capture.overflow"] == 1
    sent = len(overrides)
    wait_for(lambda: len(overrides) > sent + 2, 5, "heartbeats on the capture")
    last = overrides[-1]
    assert last.k == 0.0 and last.reason.startswith("more than 8 measurements of one capture")


def _robot_state(q: np.ndarray, q_dot: np.ndarray, tool: np.ndarray | None = None) -> RobotState:
    model = sia5d()
    centres, radii, links = model.link_spheres(q)
    now = time.time_ns()
    tcp = model.tcp_pose(q) if tool is None else model.tcp_pose(q) @ tool
    return RobotState(
        cell=CELL, seq=1, stamp_ns=now, source_stamp_ns=now, q=q, q_dot=q_dot, tcp_pose=tcp,
        link_spheres=np.column_stack([centres, radii]), sphere_link=links.astype(np.int16),
        link_names=model.link_names, applied_k=1.0, k_override=1.0, k_watchdog=1.0,
        mode="full", override_age_s=0.01, override_source_stamp_ns=None,
        overrides_rejected=0, task_time_s=0.0, cycle=0, clock="realtime", stop_time_s=0.3,
        rise_rate_per_s=2.0, control_period_s=0.008, watchdog_timeout_s=0.1,
    )  # fmt: skip


def test_the_path_ahead_of_a_robot_unlike_the_model_is_its_spheres_grown_by_its_travel(
    isolated_session,
):
    settings = SafetyFisSettings(cell=CELL, instance="fis_path", mode="peer")
    runtime = ServiceRuntime("safety_fis", settings, session=isolated_session)
    try:
        fis = SafetyFis(runtime, settings)
        q, q_dot = np.array([0.3, 0.5, 0.0, -0.8, 0.0, 0.4, 0.0]), np.full(7, 1.0)
        # The model's robot: its spheres now, then along its joint velocities.
        as_modelled = _robot_state(q, q_dot)
        path = fis._robot_status(as_modelled, with_path=True).spheres_ahead
        n = len(as_modelled.link_spheres)
        assert path.shape == (4 * n, 4)
        np.testing.assert_array_equal(path[:n], as_modelled.link_spheres)
        # A tool frame 0.2 m beyond the model's: the base it implies is 0.2 m off, so the
        # path is the state's own spheres, each grown by the most any point may travel.
        offset = np.eye(4)
        offset[2, 3] = 0.2
        other_tool = _robot_state(q, q_dot, tool=offset)
        status = fis._robot_status(other_tool, with_path=True)
        travel = settings.robot_max_speed_m_s * horizon_s(
            fis._monitor.config.separation, status, fis._monitor.reaction_time_s()
        )
        np.testing.assert_allclose(status.spheres_ahead[:, :3], other_tool.link_spheres[:, :3])
        np.testing.assert_allclose(status.spheres_ahead[:, 3],
                                   other_tool.link_spheres[:, 3] + travel)  # fmt: skip
        assert travel == pytest.approx(0.45)  # 1 m/s over T_R (0.15 s) and T_S (0.3 s)
    finally:
        runtime.close()


def test_a_clock_stepped_back_is_counted_and_logged(isolated_session, caplog):
    """A lockstep simulator started again: its captures are older than the one decided on."""
    settings = SafetyFisSettings(cell=CELL, instance="fis_clock", mode="peer", clock="lockstep")
    runtime = ServiceRuntime("safety_fis", settings, session=isolated_session)
    closest_pub = isolated_session.declare_publisher(keys.closest(CELL))
    state_pub = isolated_session.declare_publisher(keys.robot_state(CELL))
    q = np.array([0.3, 0.5, 0.0, -0.8, 0.0, 0.4, 0.0])
    try:
        fis = SafetyFis(runtime, settings)
        for stamp_ns in (40_000_000_000, 20_000_000_000):  # 40 s, then 20 s of sim time
            state = _robot_state(q, np.zeros(7)).model_copy(
                update={"stamp_ns": stamp_ns, "source_stamp_ns": stamp_ns, "clock": "lockstep"}
            )
            seen = closest(1, 1.5).model_copy(
                update={"stamp_ns": stamp_ns, "source_stamp_ns": stamp_ns,
                        "robot_state_stamp_ns": stamp_ns}
            )  # fmt: skip

            def arrived(state=state, seen=seen) -> bool:
                # The older capture is refused as out of order for a while: sent until held.
                state_pub.put(encode(state))
                closest_pub.put(encode(seen))
                latest = fis._closest.peek()
                robot = fis._robot.peek()
                return (latest is not None and latest.source_stamp_ns == seen.source_stamp_ns
                        and robot is not None and robot.stamp_ns == state.stamp_ns)  # fmt: skip

            wait_for(arrived, 5, f"the capture at {stamp_ns / 1e9:.0f} s")
            fis.decide_and_publish()
        assert runtime.counters.get("clock_steps_back") == 1
        assert fis._status_details()["clock_steps_back"] == 1
        assert "the clock stepped back" in caplog.text
    finally:
        runtime.close()
