"""Cyclic quintic task, time scaling and the simulated controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.robot_model import sia5d
from services.robot_bridge.controller import ControllerAdapter, SimulatedController
from services.robot_bridge.trajectory import (
    CyclicTask,
    JointWaypoint,
    TimeScaler,
    default_sia5d_task,
)

CONTROL_PERIOD_S = 0.008  # 125 Hz


@pytest.fixture(scope="module")
def robot():
    return sia5d()


@pytest.fixture(scope="module")
def task(robot):
    return default_sia5d_task(robot)


def two_joint_task() -> CyclicTask:
    waypoints = [
        JointWaypoint(np.array([0.0, 1.0])),
        JointWaypoint(np.array([1.0, -1.0]), dwell_s=0.5),
        JointWaypoint(np.array([0.5, 0.0])),
    ]
    return CyclicTask(waypoints, [1.0, 2.0, 1.5])


def test_period_includes_dwells():
    task = two_joint_task()
    assert task.period == pytest.approx(5.0)
    np.testing.assert_allclose(task.waypoint_times, [0.0, 1.0, 3.5])


@pytest.mark.parametrize("make_task", [two_joint_task, default_sia5d_task])
def test_waypoints_are_hit_exactly_at_rest(make_task):
    task = make_task()
    for waypoint, tau in zip(task.waypoints, task.waypoint_times, strict=True):
        for cycle in (0, 3):
            q, dq, ddq = task.evaluate_with_acceleration(tau + cycle * task.period)
            np.testing.assert_allclose(q, waypoint.q, atol=1e-12)
            np.testing.assert_allclose(dq, 0.0, atol=1e-9)
            np.testing.assert_allclose(ddq, 0.0, atol=1e-6)


def test_dwell_holds_the_waypoint():
    task = two_joint_task()
    for tau in np.linspace(1.0, 1.5, 6):
        q, dq = task.evaluate(tau)
        np.testing.assert_array_equal(q, [1.0, -1.0])
        np.testing.assert_array_equal(dq, 0.0)


def test_velocity_and_acceleration_match_finite_differences(task):
    h = 1e-6
    for tau in np.linspace(0.05, task.period - 0.05, 37):
        q_minus, dq_minus = task.evaluate(tau - h)
        q_plus, dq_plus = task.evaluate(tau + h)
        _, dq, ddq = task.evaluate_with_acceleration(tau)
        np.testing.assert_allclose(dq, (q_plus - q_minus) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(ddq, (dq_plus - dq_minus) / (2 * h), atol=1e-4)


def test_motion_is_continuous_around_the_loop(task):
    # Dense sampling across every piece boundary, including the wrap at the period.
    tau = np.linspace(-0.5, task.period + 0.5, 20001)
    q, dq, ddq = task.evaluate_with_acceleration(tau)
    step = tau[1] - tau[0]
    assert np.max(np.abs(np.diff(q, axis=0))) < 1.1 * np.max(np.abs(dq)) * step + 1e-12
    assert np.max(np.abs(np.diff(dq, axis=0))) < 1.1 * np.max(np.abs(ddq)) * step + 1e-12
    np.testing.assert_allclose(
        task.evaluate(tau[:100])[0], task.evaluate(tau[:100] + 7 * task.period)[0]
    )


def test_cycle_index(task):
    assert task.cycle_index(0.0) == 0
    assert task.cycle_index(task.period * 0.999) == 0
    assert task.cycle_index(task.period * 2.5) == 2


# Demo cell layout (cell frame, metres, z up): the robot base stands on the table top (z = 0)
# at the origin; six open parts boxes, the area shared with the worker, stand on the table.
TABLE_X = (-0.35, 1.0)
TABLE_Y = (-0.75, 0.75)
BOX_SIZE = np.array([0.16, 0.20, 0.08])
BOX_CENTRES_XY = [(x, y) for x in (0.45, 0.70) for y in (-0.30, 0.0, 0.30)]
MIN_TABLE_GAP = 0.01  # sphere bottom above the table top
MIN_BOX_GAP = 0.01  # sphere surface to a box's solid bounding box
SAMPLES_PER_CYCLE = 4001


def sample_cycle(task):
    tau = np.linspace(0.0, task.period, SAMPLES_PER_CYCLE)
    q, dq = task.evaluate(tau)
    return q, dq


def arm_spheres(robot, q):
    """Collision spheres of link_l onwards (the base and link_s sit on the table)."""
    centres, radii, links = robot.link_spheres(q)
    moving = links >= robot.link_names.index("link_l")
    return centres[:, moving], radii[moving]


def box_bounds(centre_xy):
    centre = np.array([*centre_xy, BOX_SIZE[2] / 2])
    return centre - BOX_SIZE / 2, centre + BOX_SIZE / 2


def over_box_opening(point, centre_xy):
    return bool(np.all(np.abs(point[:2] - np.asarray(centre_xy)) <= BOX_SIZE[:2] / 2))


def test_default_task_stays_in_its_workspace(robot, task):
    q, dq = sample_cycle(task)
    tcp = robot.tcp_pose(q)[:, :3, 3]
    assert 6.0 <= task.period <= 8.0
    assert 5 <= len(task.waypoints) <= 6
    assert robot.within_limits(q)
    assert np.all((tcp[:, 0] >= 0.05) & (tcp[:, 0] <= 0.80))
    assert np.all(np.abs(tcp[:, 1]) <= 0.5)
    assert np.all((tcp[:, 2] >= 0.10) & (tcp[:, 2] <= 0.50))
    # Joint speed at full override stays under half the velocity limits.
    assert np.all(np.max(np.abs(dq), axis=0) < 0.5 * robot.velocity_limits)
    np.testing.assert_allclose(np.max(np.abs(dq), axis=0), task.peak_joint_rate(), rtol=1e-3)


def test_default_task_clears_the_table_and_the_parts_boxes(robot, task):
    q, _ = sample_cycle(task)
    centres, radii = arm_spheres(robot, q)
    assert np.all(centres[..., 2] - radii >= MIN_TABLE_GAP)
    inside_table = (
        (centres[..., 0] >= TABLE_X[0])
        & (centres[..., 0] <= TABLE_X[1])
        & (np.abs(centres[..., 1]) <= TABLE_Y[1])
    )
    assert np.all(inside_table)  # the arm never leaves the table's footprint
    for centre_xy in BOX_CENTRES_XY:
        low, high = box_bounds(centre_xy)
        gap = np.linalg.norm(centres - np.clip(centres, low, high), axis=-1) - radii
        assert gap.min() >= MIN_BOX_GAP, f"box at {centre_xy}: clearance {gap.min():.3f} m"


def test_default_task_picks_at_the_feeder_and_places_into_the_shared_boxes(robot, task):
    poses = robot.tcp_pose(np.array([w.q for w in task.waypoints]))
    points, tool_z = poses[:, :3, 3], poses[:, :3, 2]
    picks = [i for i, w in enumerate(task.waypoints) if points[i, 2] < 0.2 and w.dwell_s > 0]
    places = [
        i for i in range(len(points)) if any(over_box_opening(points[i], c) for c in BOX_CENTRES_XY)
    ]
    assert len(picks) == 2 and len(places) == 2
    for i in picks:  # feeder lanes on the robot's own side, tool pointing down
        assert 0.15 <= points[i, 0] <= 0.25 and 0.35 <= abs(points[i, 1]) <= 0.45
        assert 0.10 <= points[i, 2] <= 0.20
        assert tool_z[i] @ [0.0, 0.0, -1.0] > math.cos(math.radians(5.0))
        assert task.waypoints[i].dwell_s > 0.0
    assert {math.copysign(1.0, points[i, 1]) for i in picks} == {-1.0, 1.0}  # one lane per side
    placed_into = set()
    for i in places:  # above a box opening, tool pointing (nearly) down into it
        box = next(c for c in BOX_CENTRES_XY if over_box_opening(points[i], c))
        placed_into.add(box)
        assert 0.20 <= points[i, 2] <= 0.30
        assert tool_z[i] @ [0.0, 0.0, -1.0] > math.cos(math.radians(20.0))
        assert task.waypoints[i].dwell_s > 0.0
    assert placed_into == {(0.45, 0.0), (0.45, -0.30)}
    # The path itself enters the shared area: the TCP spends time over the box openings.
    q, _ = sample_cycle(task)
    tcp = robot.tcp_pose(q)[:, :3, 3]
    over_boxes = np.array([any(over_box_opening(p, c) for c in BOX_CENTRES_XY) for p in tcp])
    assert over_boxes.mean() * task.period > 1.0


@pytest.mark.parametrize(
    ("waypoints", "durations", "message"),
    [
        ([np.zeros(7)], [1.0], "at least two"),
        ([np.zeros(7), np.ones(7) * 0.1], [1.0], "one segment duration per waypoint"),
        ([np.zeros(7), np.ones(7) * 0.1], [1.0, 0.0], "segment 1 duration"),
        ([np.zeros(7), np.ones(7) * 0.1], [1.0, math.nan], "segment 1 duration"),
        ([np.zeros(7), np.zeros(6)], [1.0, 1.0], "waypoint 1 has 6 joints"),
        ([np.zeros(6), np.zeros(6)], [1.0, 1.0], "robot 'motoman_sia5d' has 7"),
        ([np.zeros(7), np.full(7, 2.5)], [5.0, 5.0], "outside the limits"),
        ([np.zeros(7), np.full(7, 1.0)], [0.2, 5.0], "velocity limits"),
    ],
)
def test_invalid_tasks_are_refused(robot, waypoints, durations, message):
    with pytest.raises(ValueError, match=message):
        CyclicTask([JointWaypoint(q) for q in waypoints], durations, model=robot)


def test_invalid_waypoints_are_refused():
    with pytest.raises(ValueError, match="finite"):
        JointWaypoint(np.array([0.0, math.inf]))
    with pytest.raises(ValueError, match="dwell_s"):
        JointWaypoint(np.zeros(2), dwell_s=-1.0)


def test_time_scaler_advances_by_k_dt_and_refuses_bad_input():
    scaler = TimeScaler(1.0)
    assert scaler.advance(0.5, 0.2) == pytest.approx(1.1)
    assert scaler.advance(0.0, 10.0) == pytest.approx(1.1)
    for k, dt in ((-0.1, 0.01), (1.2, 0.01), (math.nan, 0.01), (0.5, -0.01)):
        with pytest.raises(ValueError):
            scaler.advance(k, dt)
    assert scaler.tau == pytest.approx(1.1)


# Piecewise-constant override profiles: (k, number of control periods) pieces.
k_profiles = st.lists(
    st.tuples(st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0)), st.integers(1, 200)),
    min_size=1,
    max_size=8,
)


@settings(max_examples=40, deadline=None)
@given(profile=k_profiles, tau0=st.floats(0.0, 20.0))
def test_any_override_profile_follows_the_nominal_path(robot, task, profile, tau0):
    controller = SimulatedController(robot, task, tau0=tau0)
    expected_tau = tau0
    previous_tau = tau0
    for k, steps in profile:
        controller.write_speed_override(k)
        for _ in range(steps):
            controller.step(CONTROL_PERIOD_S)
            expected_tau += k * CONTROL_PERIOD_S
            q, q_dot = controller.read_joint_state()
            nominal_q, nominal_dq = task.evaluate(expected_tau)
            assert controller.tau >= previous_tau
            previous_tau = controller.tau
            np.testing.assert_allclose(controller.tau, expected_tau, rtol=0, atol=1e-9)
            np.testing.assert_allclose(q, nominal_q, atol=1e-9)
            np.testing.assert_allclose(q_dot, k * nominal_dq, atol=1e-9)
            assert np.all(np.abs(q_dot) <= robot.velocity_limits)
    assert controller.cycle_count == math.floor(expected_tau / task.period + 1e-12)


def test_slow_and_fast_runs_visit_the_same_configurations(robot, task):
    """Halving k reaches every configuration of a full-speed run, at twice the time."""
    fast, slow = SimulatedController(robot, task), SimulatedController(robot, task)
    fast.write_speed_override(1.0)
    slow.write_speed_override(0.5)
    for _ in range(300):
        fast.step(CONTROL_PERIOD_S)
        slow.step(CONTROL_PERIOD_S)
        slow.step(CONTROL_PERIOD_S)
        np.testing.assert_allclose(slow.read_joint_state()[0], fast.read_joint_state()[0])
        np.testing.assert_allclose(slow.read_joint_state()[1], 0.5 * fast.read_joint_state()[1])


def test_simulated_controller_starts_still_and_counts_cycles(robot, task):
    controller = SimulatedController(robot, task)
    assert isinstance(controller, ControllerAdapter)
    start_q, start_dq = controller.read_joint_state()
    controller.step(CONTROL_PERIOD_S)  # register is 0 until written
    np.testing.assert_array_equal(controller.read_joint_state()[0], start_q)
    np.testing.assert_array_equal(start_dq, 0.0)
    np.testing.assert_allclose(controller.tcp, robot.tcp_pose(task.waypoints[0].q))
    controller.write_speed_override(1.0)
    steps_per_cycle = math.ceil(task.period / CONTROL_PERIOD_S)
    for _ in range(steps_per_cycle):
        controller.step(CONTROL_PERIOD_S)
    assert controller.cycle_count == 1
    for bad in (-0.01, 1.01, math.nan):
        with pytest.raises(ValueError):
            controller.write_speed_override(bad)
    assert controller.speed_override == 1.0


def test_the_demo_task_keeps_every_robot_point_within_the_fis_limits():
    # The safety FIS bounds how much faster the robot may approach before it stops by a top
    # speed and acceleration of any point at k = 1; the demo cell's task must keep within
    # them everywhere on the link spheres' surfaces.
    from services.safety_fis.monitor import MonitorConfig

    model = sia5d()
    task = default_sia5d_task(model)
    offsets = np.vstack([np.zeros(3), np.eye(3), -np.eye(3)])

    def surface(tau: float) -> np.ndarray:
        centres, radii, _ = model.link_spheres(task.evaluate(tau)[0])
        return (centres[:, None, :] + offsets * radii[:, None, None]).reshape(-1, 3)

    h = 1e-3
    fastest = steepest = 0.0
    for tau in np.linspace(0.0, task.period, 600, endpoint=False):
        before, now, after = surface(tau - h), surface(tau), surface(tau + h)
        fastest = max(fastest, float(np.linalg.norm(after - before, axis=1).max()) / (2 * h))
        change = np.linalg.norm(after - 2 * now + before, axis=1).max() / h**2
        steepest = max(steepest, float(change))
    config = MonitorConfig()
    assert 0.5 < fastest < config.robot_max_speed_m_s
    assert 1.0 < steepest < config.robot_max_acceleration_m_s2
