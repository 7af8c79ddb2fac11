"""Procedural worker and capsule body: timing profile, arm IK, reach truth, non-reaching motion."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.workcell_sim.body import (
    KEYPOINT_INDEX,
    KEYPOINTS,
    BodyDimensions,
    BodyPose,
    body_capsules,
)
from services.workcell_sim.worker import (
    BOX_HALF_SIZE,
    ENTRY_X,
    IDLE_KINDS,
    NO_REACH,
    REGION_CENTRES,
    REGION_TOP_Z,
    IdleMotion,
    ReachEvent,
    Worker,
    WorkerScript,
    minimum_jerk,
    minimum_jerk_rate,
    region_of,
    regions_of,
    solve_arm_ik,
)

ARM_POINTS = [KEYPOINT_INDEX[f"{s}_{j}"] for s in "lr" for j in ("elbow", "wrist", "hand")]
SEEDS = (0, 1, 2, 3)
FORWARD = np.array([-1.0, 0.0, 0.0])


@functools.cache
def worker(seed: int) -> Worker:
    return Worker.from_seed(seed, 60.0)


def idle_events(w: Worker) -> list[IdleMotion]:
    return [e for e in w.script.events if isinstance(e, IdleMotion)]


def reach_events(w: Worker) -> list[ReachEvent]:
    return [e for e in w.script.events if isinstance(e, ReachEvent)]


# --- minimum jerk -----------------------------------------------------------------------
def test_minimum_jerk_endpoints_and_midpoint():
    assert minimum_jerk(0.0) == 0.0
    assert minimum_jerk(1.0) == pytest.approx(1.0, abs=1e-12)
    assert minimum_jerk(0.5) == pytest.approx(0.5, abs=1e-12)
    assert minimum_jerk_rate(0.0) == 0.0 and minimum_jerk_rate(1.0) == 0.0
    # Zero acceleration at both ends: the second difference vanishes faster than h^2.
    h = 1e-4
    for tau in (h, 1.0 - h):
        accel = (minimum_jerk(tau + h) - 2 * minimum_jerk(tau) + minimum_jerk(tau - h)) / h**2
        assert abs(accel) < 1e-2
    # Peak speed of the profile is 15/8 of the mean.
    assert minimum_jerk_rate(0.5) == pytest.approx(1.875)


@given(st.floats(0.0, 1.0))
def test_minimum_jerk_is_symmetric_and_monotone(tau):
    assert minimum_jerk(tau) + minimum_jerk(1.0 - tau) == pytest.approx(1.0, abs=1e-12)
    assert minimum_jerk_rate(tau) == pytest.approx(minimum_jerk_rate(1.0 - tau), abs=1e-9)
    assert minimum_jerk_rate(tau) >= 0.0
    assert minimum_jerk(min(tau + 1e-3, 1.0)) >= minimum_jerk(tau)


def test_minimum_jerk_clamps_outside_unit_interval():
    assert minimum_jerk(-0.5) == 0.0 and minimum_jerk(1.5) == 1.0
    assert minimum_jerk_rate(-0.1) == 0.0 and minimum_jerk_rate(1.1) == 0.0


# --- inverse kinematics -----------------------------------------------------------------
unit_vectors = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.2)


@settings(max_examples=200)
@given(
    upper=st.floats(0.2, 0.4),
    lower=st.floats(0.2, 0.4),
    reach=st.floats(0.05, 0.995),
    direction=unit_vectors,
    swivel=st.floats(-1.5, 1.5),
    side=st.sampled_from([-1.0, 1.0]),
)
def test_ik_reaches_target_exactly_with_segment_lengths(
    upper, lower, reach, direction, swivel, side
):
    shoulder = np.array([1.1, 0.2 * side, 0.6])
    lo, hi = abs(upper - lower) + 1e-3, upper + lower - 1e-3
    target = shoulder + (lo + reach * (hi - lo)) * np.asarray(direction) / np.linalg.norm(direction)
    elbow, end = solve_arm_ik(shoulder, target, upper, lower, swivel, [0, side, 0], FORWARD)
    np.testing.assert_allclose(end, target, atol=1e-9)
    assert np.linalg.norm(elbow - shoulder) == pytest.approx(upper, abs=1e-9)
    assert np.linalg.norm(end - elbow) == pytest.approx(lower, abs=1e-9)


def test_ik_elbow_is_down_and_out():
    shoulder = np.array([1.1, 0.2, 0.6])
    target = shoulder + np.array([-0.45, 0.0, -0.1])
    outward = np.array([0.0, 1.0, 0.0])
    plain, _ = solve_arm_ik(shoulder, target, 0.3, 0.28, 0.0, outward, FORWARD)
    swivelled, _ = solve_arm_ik(shoulder, target, 0.3, 0.28, 0.5, outward, FORWARD)
    midline_z = 0.5 * (shoulder[2] + target[2])
    assert plain[2] < midline_z - 0.05
    assert swivelled[1] > plain[1] + 0.03


def test_ik_clamps_unreachable_target_along_the_arm():
    shoulder = np.zeros(3)
    elbow, end = solve_arm_ik(shoulder, [-2.0, 0.0, 0.0], 0.3, 0.25, 0.3, [0, 1, 0], FORWARD)
    np.testing.assert_allclose(end, [-0.55, 0.0, 0.0], atol=1e-6)
    assert np.linalg.norm(elbow) == pytest.approx(0.3)


def test_ik_elbow_moves_continuously_as_the_arm_rises():
    # Sweeping the hand from below the shoulder to above the head must not flip the elbow.
    shoulder = np.array([1.1, 0.2, 0.6])
    previous = None
    for angle in np.linspace(-1.4, 1.4, 300):
        target = shoulder + 0.4 * np.array([-np.cos(angle), -0.2, np.sin(angle)])
        elbow, _ = solve_arm_ik(shoulder, target, 0.3, 0.26, 0.4, [0, 1, 0], FORWARD)
        if previous is not None:
            assert np.linalg.norm(elbow - previous) < 0.02
        previous = elbow


# --- regions ----------------------------------------------------------------------------
def test_region_index_is_row_major_from_the_far_left_box():
    assert [region_of([*c, 0.1]) for c in REGION_CENTRES] == list(range(6))
    assert region_of([0.45, -0.30, 0.1]) == 0
    assert region_of([0.70, 0.30, 0.1]) == 5
    assert region_of([0.70, 0.0, REGION_TOP_Z + 0.01]) == -1
    between_rows = 0.5 * (REGION_CENTRES[0, 0] + REGION_CENTRES[3, 0])
    assert region_of([between_rows, 0.0, 0.1]) == -1
    edge = REGION_CENTRES[4] + np.array(BOX_HALF_SIZE) * 0.99
    assert region_of([*edge, 0.0]) == 4
    assert list(regions_of([[0.45, 0.0, 0.05], [1.0, 0.0, 0.05]])) == [1, -1]


# --- reaches ----------------------------------------------------------------------------
def test_script_timing_follows_the_brief():
    for seed in SEEDS:
        script = worker(seed).script
        reaches = reach_events(worker(seed))
        assert reaches, "a minute of work holds reaches"
        for e in reaches:
            assert 0.6 <= e.duration_s <= 1.4 and 0.6 <= e.return_s <= 1.4
            assert 0.3 <= e.dwell_s <= 1.0
        ends = [e.end_s for e in script.events]
        starts = [e.start_s for e in script.events]
        assert all(s >= script.arrived_s for s in starts)
        assert all(a <= b for a, b in zip(ends[:-1], starts[1:], strict=True)), "no overlap"
        assert ends[-1] <= script.leave_s


def test_each_reach_enters_its_box_when_the_truth_says():
    for seed in SEEDS:
        w = worker(seed)
        by_start = {r.start_s: r for r in w.reaches}
        for event in reach_events(w):
            truth = by_start[event.start_s]
            hand = KEYPOINT_INDEX[f"{event.hand[0]}_hand"]
            assert truth.region == event.region and truth.hand == event.hand
            assert event.start_s < truth.end_s <= event.start_s + event.duration_s
            # The end is the first entry into the box region: not before, and then inside.
            for t in np.arange(event.start_s, truth.end_s - 1e-3, 0.01):
                assert region_of(w.pose_at(t).points[hand]) != event.region
            assert region_of(w.pose_at(truth.end_s).points[hand]) == event.region
            # Holding the part: the hand is at the grasp point in the box.
            dwell = event.start_s + event.duration_s
            np.testing.assert_allclose(
                w.pose_at(dwell).points[hand], w.grasp_point(event), atol=1e-6
            )
            assert region_of(w.pose_at(dwell + 0.5 * event.dwell_s).points[hand]) == event.region
            assert w.truth_at(0.5 * (event.start_s + truth.end_s)) == truth
            assert w.truth_at(truth.end_s + 0.05) == NO_REACH


def test_reaches_use_both_hands_and_every_box():
    reaches = [r for seed in SEEDS for r in worker(seed).reaches]
    assert {r.hand for r in reaches} == {"left", "right"}
    assert {r.region for r in reaches} == set(range(6))
    # Nearest hand by default: the outer columns are mostly reached with their own side's hand.
    own_side = [
        r.hand == ("left" if r.region % 3 == 0 else "right") for r in reaches if r.region % 3 != 1
    ]
    assert np.mean(own_side) > 0.7


def test_far_boxes_make_the_worker_lean_further():
    w = worker(0)
    lean = {0: [], 1: []}
    for e in reach_events(w):
        pose = w.pose_at(e.start_s + e.duration_s)
        lean[e.region // 3].append(pose["pelvis"][0] - pose["sternum"][0])
    assert lean[0] and lean[1]
    assert np.mean(lean[0]) > np.mean(lean[1]) + 0.03


# --- non-reaching motion ----------------------------------------------------------------
def test_non_reaching_motions_never_enter_a_box():
    kinds = set()
    for seed in SEEDS:
        w = worker(seed)
        spans = [(e.start_s, e.end_s) for e in idle_events(w)]
        kinds |= {e.kind for e in idle_events(w)}
        spans += [(0.0, w.script.arrived_s), (w.script.leave_s, w.duration_s + 5.0)]
        for start, end in spans:
            for t in np.arange(start, end, 0.04):
                pose = w.pose_at(t)
                if pose is not None:
                    assert (regions_of(pose.points[ARM_POINTS]) < 0).all(), (seed, t)
                    assert w.truth_at(t) == NO_REACH
    assert kinds == set(IDLE_KINDS), "every kind of idle motion was exercised"


def test_rest_between_events_is_outside_every_box():
    w = worker(1)
    for t in np.arange(w.script.arrived_s, w.script.leave_s, 0.1):
        if w.event_at(t) is None:
            assert (regions_of(w.pose_at(t).points[ARM_POINTS]) < 0).all()


# --- determinism, presence, body --------------------------------------------------------
def test_deterministic_per_seed():
    a, b = Worker.from_seed(11, 30.0), Worker.from_seed(11, 30.0)
    assert a.script == b.script and a.dims == b.dims and a.reaches == b.reaches
    for t in np.linspace(0.0, 30.0, 77):
        pa, pb = a.pose_at(t), b.pose_at(t)
        assert (pa is None) == (pb is None)
        if pa is not None:
            np.testing.assert_array_equal(pa.points, pb.points)
    assert Worker.from_seed(12, 30.0).script != a.script


def test_capsule_lengths_are_constant_over_time():
    w = worker(2)
    lengths = []
    for t in np.arange(0.0, w.duration_s, 0.1):
        pose = w.pose_at(t)
        if pose is not None:
            caps = body_capsules(pose, w.dims)
            lengths.append(np.linalg.norm(caps.b - caps.a, axis=1))
    lengths = np.array(lengths)
    assert len(lengths) > 400
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), atol=1e-6)
    names = body_capsules(w.pose_at(10.0), w.dims).names
    assert lengths[0][names.index("r_upper_arm")] == pytest.approx(w.dims.upper_arm_length)
    assert lengths[0][names.index("l_forearm")] == pytest.approx(w.dims.forearm_length)


def test_motion_is_smooth_without_elbow_flips():
    # An IK flip or a path through the shoulder shows up as a keypoint jumping between frames.
    for seed in (0, 1):
        w = worker(seed)
        previous = None
        for t in np.arange(0.0, w.duration_s, 0.025):
            pose = w.pose_at(t)
            if pose is not None and previous is not None:
                assert np.linalg.norm(pose.points - previous.points, axis=1).max() < 5.0 * 0.025
            previous = pose


def test_walks_in_from_outside_and_out_again():
    w = worker(3)
    s = w.script
    assert not w.present_at(-0.1) and w.pose_at(-0.1) is None
    assert w.pose_at(0.0)["pelvis"][0] == pytest.approx(ENTRY_X, abs=0.03)
    arrived = w.pose_at(s.arrived_s)
    assert arrived["pelvis"][0] == pytest.approx(1.15, abs=0.05)
    heights = [w.pose_at(t)["pelvis"][2] for t in np.linspace(0.2 * s.walk_s, 0.8 * s.walk_s, 40)]
    assert np.ptp(heights) > 0.01, "a gait bob while walking"
    assert not w.present_at(s.duration_s + 0.1) and w.pose_at(s.duration_s + 0.1) is None
    last = max(t for t in np.arange(s.leave_s, s.duration_s, 0.05) if w.present_at(t))
    assert w.pose_at(last)["pelvis"][0] > 2.3


def test_absent_worker_has_no_pose_and_no_reach():
    w = Worker(WorkerScript.generate(5, 20.0, present=False))
    assert w.script.events == ()
    assert all(w.pose_at(t) is None and w.truth_at(t) == NO_REACH for t in np.linspace(0, 20, 9))


def test_standing_keypoints_match_the_cell_heights():
    w = Worker.from_seed(0, 10.0, vary_body=False, walk_in=False, walk_out=False)
    pose = w.pose_at(0.1)
    # 1.75 m person at a 0.80 m table, upper body leaning slightly over the resting hands.
    assert 0.55 < pose["l_shoulder"][2] < 0.67
    assert 0.75 < pose["head"][2] < 0.90
    assert pose["pelvis"][2] == pytest.approx(0.15, abs=0.01)
    for hand in ("l_hand", "r_hand"):
        assert pose[hand][0] == pytest.approx(0.91, abs=0.03) and 0.0 < pose[hand][2] < 0.1
    assert pose["r_hand"][1] > 0 > pose["l_hand"][1], "facing -x the right hand is at +y"


def test_body_capsules_parts_and_materials():
    pose = Worker.from_seed(0, 10.0, walk_in=False).pose_at(1.0)
    caps = body_capsules(pose, BodyDimensions(sleeves_rolled=False))
    assert caps.a.shape == caps.b.shape == (len(caps.names), 3)
    assert len(caps.radii) == len(caps.materials) == len(caps.names)
    material = dict(zip(caps.names, caps.materials, strict=True))
    assert material["head"] == material["l_hand"] == "skin"
    assert material["chest"] == material["r_upper_arm"] == material["l_forearm"] == "cloth"
    np.testing.assert_array_equal(
        caps.a[caps.names.index("head")], caps.b[caps.names.index("head")]
    )
    rolled = body_capsules(pose, BodyDimensions(sleeves_rolled=True))
    assert dict(zip(rolled.names, rolled.materials, strict=True))["l_forearm"] == "skin"


def test_body_dimensions_sample_is_plausible_and_seeded():
    samples = [BodyDimensions.sample(np.random.default_rng(i)) for i in range(50)]
    assert all(1.55 <= d.stature <= 1.95 for d in samples)
    assert all(0.22 < d.upper_arm_length < 0.40 and 0.18 < d.forearm_length < 0.33 for d in samples)
    assert len({d.stature for d in samples}) == 50
    assert BodyDimensions.sample(np.random.default_rng(3)) == samples[3]
    assert 0.1 < np.mean([d.sleeves_rolled for d in samples]) < 0.6
    with pytest.raises(ValueError):
        BodyDimensions(upper_arm_length=-0.1)


def test_body_pose_validates_and_names_rows():
    points = np.arange(len(KEYPOINTS) * 3, dtype=float).reshape(-1, 3)
    pose = BodyPose(points)
    np.testing.assert_array_equal(pose["pelvis"], points[3])
    np.testing.assert_array_equal(np.asarray(pose), points)
    assert BodyPose.from_dict(pose.as_dict()).points.tolist() == points.tolist()
    np.testing.assert_array_equal(pose.translated([1, 0, 0])["head"], points[0] + [1, 0, 0])
    with pytest.raises(ValueError):
        BodyPose(points[:5])
    with pytest.raises(ValueError):
        BodyPose(np.full_like(points, np.nan))
