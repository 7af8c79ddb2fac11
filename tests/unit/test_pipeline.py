"""The perception pipeline on simulated frames against the simulator's ground truth."""

import numpy as np
import pytest

from common.geometry import capsules_to_spheres_min_distance
from common.robot_model import sia5d
from services.robot_bridge.trajectory import default_sia5d_task
from services.safety_fis.separation import SeparationParameters
from services.sensor_fusion.fusion import sees_point
from services.sensor_fusion.pipeline import (
    PerceptionConfig,
    PerceptionPipeline,
    robot_pixels,
    thin_points,
)
from services.sensor_fusion.segmentation import BackgroundModel, pixels_to_cell_points
from services.sensor_fusion.self_filter import remove_robot_points
from services.sensor_fusion.validation import VerdictBook
from services.workcell_sim.body import KEYPOINT_INDEX, BodyDimensions, BodyPose
from services.workcell_sim.motion import EPISODE_S, ProceduralEpisodes
from services.workcell_sim.scene import default_layout
from services.workcell_sim.worker import NO_REACH
from services.workcell_sim.world import RobotGeometry, Workcell, robot_body, worker_body
from tools.simcell import commissioned_cameras, depth_cameras, pinhole, robot_at


def _robot(q):
    model = sia5d()
    centres, radii, links = model.link_spheres(q)
    spheres = np.column_stack([centres, radii])
    return RobotGeometry(spheres, model.link_transforms(q)[1:, :3, 3]), spheres, links


@pytest.fixture(scope="module")
def setup():
    """The backgrounds as sensor fusion has them once the robot has run one task cycle in
    the empty cell: fitted with the robot at home, what it hid there learned as it moved."""
    q0 = np.zeros(7)
    geometry, spheres, links = _robot(q0)
    empty = Workcell(None, seed=11)
    home = depth_cameras(empty.rig, [empty.step(i / 30, geometry) for i in range(15)], geometry)
    thermal = pinhole(next(s for s in empty.rig if s.kind == "thermal"))
    pipeline = PerceptionPipeline(PerceptionConfig(), dict(home), thermal)
    first_cycle = [_perceive_empty(pipeline, empty, float(t))
                   for t in np.arange(0.0, default_sia5d_task().period, 1 / 30)]  # fmt: skip
    return dict(pipeline.cameras), thermal, geometry, spheres, links, home, first_cycle, pipeline


def _perceive_empty(pipeline, cell, t: float):
    """The pipeline on the empty cell, the robot at time t of its task."""
    model, task = sia5d(), default_sia5d_task()
    centres, radii, links = model.link_spheres(task.evaluate(t)[0])
    frames = cell.step(t, robot_at(model, task, t))
    return pipeline.process(frames.depth_mm, np.column_stack([centres, radii]), links, t,
                            frames.temperature_c["thermal"])  # fmt: skip


def test_empty_cell_has_no_people(setup):
    cameras, thermal, geometry, spheres, links, *_ = setup
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal)
    empty = Workcell(None, seed=12)
    for i in range(5):
        frames = empty.step(i / 30, geometry)
        result = pipeline.process(frames.depth_mm, spheres, links, i / 30,
                                  frames.temperature_c["thermal"])  # fmt: skip
        assert result.clusters == () and result.closest is None


def test_the_worker_is_found_and_the_closest_pair_tracked(setup):
    cameras, thermal, geometry, spheres, links, *_ = setup
    verdicts = VerdictBook(confirmations=1)
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal, verdicts)
    cell = Workcell(ProceduralEpisodes(3), seed=13, decoys=False)
    ids = set()
    for i in range(20):
        t = 10.0 + i / 30
        frames = cell.step(t, geometry)
        result = pipeline.process(frames.depth_mm, spheres, links, t,
                                  frames.temperature_c["thermal"])  # fmt: skip
        assert frames.truth.worker_present
        assert result.clusters, "the worker must be found whenever visible"
        assert result.closest is not None
        # The measured distance is within a few cm of the simulator's true one.
        assert abs(result.closest.distance_m - frames.truth.min_distance_m) < 0.06
        ids.add(result.closest_cluster_id)
    assert len(ids) == 1, "the worker keeps one cluster id"
    assert result.tracked is not None and not result.tracked.restarted
    assert set(result.stage_ms) >= {"foreground", "self_filter", "clustering", "closest", "kalman"}
    warm = np.concatenate([c.temperatures_c for c in result.clusters])
    assert np.nanmax(warm) > 33.0, "skin is seen by the thermal camera"


@pytest.mark.parametrize("guard_m", [0.0, 10.0])
def test_a_cluster_shown_not_a_person_counts_only_within_the_decoy_guard(setup, guard_m):
    cameras, thermal, geometry, spheres, links, *_ = setup
    verdicts = VerdictBook(confirmations=1)
    pipeline = PerceptionPipeline(PerceptionConfig(decoy_guard_m=guard_m), cameras, thermal,
                                  verdicts)  # fmt: skip
    cell = Workcell(ProceduralEpisodes(3), seed=13, decoys=False)
    for i in range(5):
        frames = cell.step(10.0 + i / 30, geometry)
        result = pipeline.process(frames.depth_mm, spheres, links, 10.0 + i / 30)
    owner = next(c for c in result.clusters if c.cluster_id == result.closest_cluster_id)
    verdicts.record(owner.cluster_id, 0.1, 10.0, len(owner.points))
    frames = cell.step(10.0 + 5 / 30, geometry)
    later = pipeline.process(frames.depth_mm, spheres, links, 10.0 + 5 / 30)
    labels = {c.cluster_id: c.label for c in later.clusters}
    assert labels[owner.cluster_id] == "not_person"
    if guard_m == 0.0:  # shown not a person: it no longer counts
        assert later.closest is None or later.closest_cluster_id != owner.cluster_id
    else:  # within the guard it counts whatever the detector said
        assert later.closest_cluster_id == owner.cluster_id


def test_a_tool_in_hand_is_cold_and_the_skin_warm(setup):
    """The thermal point cloud tells a held screwdriver (23 C) from the hand holding it."""
    cameras, thermal, geometry, spheres, links, *_ = setup
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal, VerdictBook())
    motion = ProceduralEpisodes(3)
    cell = Workcell(motion, seed=13, decoys=False)
    checked = 0
    for t in np.arange(0.0, 48.0, 0.25):
        tool, in_hand = cell.tool_at(t)
        if not in_hand:
            continue
        frames = cell.step(t, geometry)
        result = pipeline.process(frames.depth_mm, spheres, links, t,
                                  frames.temperature_c["thermal"])  # fmt: skip
        points = np.concatenate([c.points for c in result.clusters])
        temperatures = np.concatenate([c.temperatures_c for c in result.clusters])
        on_tool = _near_capsules(points, tool, 0.005) & np.isfinite(temperatures)
        body, _ = worker_body(motion.pose_at(t), motion.dims, cell.layout.floor_z)
        away = ~_near_capsules(points, body, 0.015)  # not on the hand holding it
        if np.count_nonzero(on_tool & away) < 3:
            continue  # the tool is hidden from the cameras at this instant
        checked += 1
        assert np.median(temperatures[on_tool & away]) < 28.0, "the tool reads cold"
        head = np.linalg.norm(points - frames.truth.keypoints[KEYPOINT_INDEX["head"]], axis=1)
        skin = (head < 0.08) & np.isfinite(temperatures)
        if skin.any():
            assert np.median(temperatures[skin]) > 32.0, "the face reads warm"
    assert checked >= 3, "the tool must be seen held at some instants"


def _near_capsules(points, capsules, tolerance_m):
    near = np.zeros(len(points), dtype=bool)
    for a, b, radius in zip(capsules.a, capsules.b, capsules.radii, strict=True):
        axis = b - a
        along = np.clip((points - a) @ axis / max(float(axis @ axis), 1e-12), 0.0, 1.0)
        distance = np.linalg.norm(points - (a + along[:, None] * axis), axis=1)
        near |= distance < radius + tolerance_m
    return near


def test_nothing_is_found_when_only_the_robot_moves(setup):
    """The background was taken with the robot at home. Along its task the robot is
    foreground everywhere else, and the self-filter must remove all of it. What it hid at
    home is foreground as it moves off (it may be anyone), until a few frame sets have
    shown it with nobody near (some of it only for a frame a cycle): from the third task
    cycle on nothing is found anywhere."""
    cameras, _, _, _, _, home, first_cycle, pipeline = setup
    assert first_cycle[0].clusters, "what the robot hid at home is not known at first"
    assert sum(r.background_learned_px for r in first_cycle) > 10_000
    hidden = sum(int(c.background.unlearned.sum()) for c in home.values())
    still = sum(int(c.background.unlearned.sum()) for c in cameras.values())
    assert still < hidden / 2  # the rest: the base, which never moves
    empty = Workcell(None, seed=14)
    period = default_sia5d_task().period
    for t in np.arange(period, 2 * period, 1 / 30):
        _perceive_empty(pipeline, empty, float(t))
    for t in np.linspace(2 * period, 3 * period, 40, endpoint=False):
        result = _perceive_empty(pipeline, empty, float(t))
        assert result.clusters == (), f"the moving robot seen as a person at t = {t:.2f} s"


def test_the_worker_is_found_whenever_visible(setup):
    """Through whole procedural episodes (entering, reaching, leaving), the robot working."""
    cameras, thermal, *_ = setup
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal)
    model, task = sia5d(), default_sia5d_task()
    episodes = ProceduralEpisodes(5)
    cell = Workcell(episodes, seed=15, decoys=False)
    specs = [s for s in cell.rig if s.kind == "depth"]
    errors, unseen = [], []
    for t in np.arange(0.0, 3 * EPISODE_S, 0.4):
        q = task.evaluate(float(t))[0]
        centres, radii, links = model.link_spheres(q)
        geometry = robot_at(model, task, float(t))
        frames = cell.step(float(t), geometry)
        result = pipeline.process(frames.depth_mm, np.column_stack([centres, radii]), links,
                                  float(t), frames.temperature_c["thermal"])  # fmt: skip
        truth = frames.truth
        if not truth.worker_present or not any(_in_view(s, truth.keypoints) for s in specs):
            continue
        assert result.closest is not None, f"worker in view but not found at t = {t:.1f} s"
        body, _ = worker_body(episodes.pose_at(float(t)), episodes.dims, cell.layout.floor_z)
        to_body = capsules_to_spheres_min_distance(body, robot_body(geometry).spheres).distance
        errors.append(abs(result.closest.distance_m - float(to_body)))
        unseen.append(result.closest.distance_m - truth.min_distance_m)
    assert len(errors) > 100
    # Voxels, the robot padding (hand points near the robot are cut) and occlusion: the
    # sensor-side uncertainty the safety FIS covers with Z_S.
    assert np.percentile(errors, 99) < 0.06 and max(errors) < 0.15
    # The screwdriver's shaft (16 mm thick) is finer than the cameras resolve at times: the
    # truth, which holds it, is then up to its length nearer than perception's distance.
    # That is what the intrusion distance C (ISO 13855, 0.208 m for a 40 mm detection
    # capability) in S is for.
    assert 0.05 < max(unseen) < SeparationParameters().c


def _in_view(spec, keypoints) -> bool:
    """Most of the worker's keypoints project into the camera's image within its range."""
    uv, z = spec.project(keypoints)
    k = spec.intrinsics
    inside = (z > 0.3) & (z < spec.max_range_m)
    inside &= (uv[:, 0] >= 0) & (uv[:, 0] < k.width) & (uv[:, 1] >= 0) & (uv[:, 1] < k.height)
    return bool(inside.mean() > 0.5)


# Stated tolerances (median, p90 of |v - v_true|, m/s) at hand speeds up to 1.2 m/s; measured
# 0.22 and 0.55 with constant velocity, 0.30 and 0.78 with constant acceleration. Both lag
# the hand's accelerations and follow the closest point's sliding over the hand's surface;
# constant acceleration lags less and is noisier (bench_tracking_lag.py weighs the two).
VELOCITY_TOLERANCE = {"constant_velocity": (0.25, 0.6), "constant_acceleration": (0.35, 0.85)}


@pytest.mark.parametrize("model", sorted(VELOCITY_TOLERANCE))
def test_the_tracked_velocity_follows_the_reaching_hand(setup, model):
    """Kalman velocity of the closest point against the true hand velocity (central
    differences of the simulator's keypoints) while the reaching hand is the closest part.

    The robot is out of the frames (its absence is no foreground) and a probe sphere 0.25 m
    above the target box stands in for it, so the hand reaching in is the closest part."""
    cameras, thermal, *_ = setup
    motion = ProceduralEpisodes(3)
    cell = Workcell(motion, seed=16, decoys=False)
    boxes = default_layout().box_centres_xy
    dt = 1 / 30
    reaches = {motion.truth_at(t) for t in np.arange(0.0, EPISODE_S, 0.1)} - {motion.truth_at(0)}
    errors, speeds = [], []
    for reach in sorted(reaches, key=lambda r: r.start_s):
        pipeline = PerceptionPipeline(PerceptionConfig(tracking_model=model), cameras, thermal)
        probe = np.array([[*boxes[reach.region], 0.25, 0.05]])
        hand = KEYPOINT_INDEX[f"{reach.hand[0]}_hand"]
        since_restart = 0
        for t in np.arange(reach.start_s - 0.3, reach.end_s + 0.6, dt):
            frames = cell.step(t, None)
            result = pipeline.process(frames.depth_mm, probe, np.array([0]), t)
            if result.tracked is None or result.tracked.restarted:
                since_restart = 0
                continue
            since_restart += 1
            true_velocity = (np.asarray(motion.pose_at(t + dt / 2))[hand]
                             - np.asarray(motion.pose_at(t - dt / 2))[hand]) / dt  # fmt: skip
            on_hand = np.linalg.norm(result.closest.human_point - frames.truth.keypoints[hand])
            if on_hand < 0.12 and since_restart >= 8:  # the filter has settled on the hand
                errors.append(np.linalg.norm(result.tracked.velocity - true_velocity))
                speeds.append(np.linalg.norm(true_velocity))
    summary = (np.median(errors), np.percentile(errors, 90), max(speeds), len(errors))
    assert len(errors) > 30 and max(speeds) > 0.5, summary
    median, p90 = VELOCITY_TOLERANCE[model]
    assert np.median(errors) < median and np.percentile(errors, 90) < p90, summary


def test_thin_points_keeps_the_first_point_of_every_voxel():
    rng = np.random.default_rng(3)
    points = (rng.normal(size=(2000, 3)) * 0.4).astype(np.float32)  # both signs
    points[1000:] = points[:1000] + 0.001  # a near twin of each, mostly in the same voxel
    keep = thin_points(points, 0.04)
    cells = [tuple(c) for c in np.floor(points / 0.04).astype(np.int64)]
    first: dict[tuple, int] = {}
    for i, cell in enumerate(cells):
        first.setdefault(cell, i)
    assert keep.tolist() == sorted(first.values())
    assert thin_points(np.zeros((0, 3), np.float32), 0.04).shape == (0,)
    with pytest.raises(ValueError, match="too far"):
        thin_points(np.array([[1e6, 0.0, 0.0]], np.float32), 0.04)


def test_the_closest_temperature_is_of_the_point_itself(setup):
    """Where the depth camera beside the thermal camera sees something nearer than the
    closest point (the arm, the worker's other hand), the thermal reading there is of that:
    the closest temperature is unknown then (the FIS takes skin), and a reading otherwise."""
    cameras, thermal, *_ = setup
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal,
                                  thermal_viewpoint="kinect")  # fmt: skip
    model, task = sia5d(), default_sia5d_task()
    cell = Workcell(ProceduralEpisodes(5), seed=15, decoys=False)
    seen, hidden = [], 0
    for t in np.arange(2.0, 2 * EPISODE_S, 0.2):
        q = task.evaluate(float(t))[0]
        centres, radii, links = model.link_spheres(q)
        frames = cell.step(float(t), robot_at(model, task, float(t)))
        result = pipeline.process(frames.depth_mm, np.column_stack([centres, radii]), links,
                                  float(t), frames.temperature_c["thermal"])  # fmt: skip
        if result.closest is None:
            continue
        visible = sees_point(result.closest.human_point, frames.depth_mm["kinect"],
                             cameras["kinect"])  # fmt: skip
        if visible and result.closest_temperature_c is not None:
            seen.append(result.closest_temperature_c)
        else:
            assert result.closest_temperature_c is None
            hidden += not visible
    assert len(seen) > 20 and hidden > 5, (len(seen), hidden)
    assert max(seen) > 32.0  # skin among them (a held tool reads cold)
    without = PerceptionPipeline(PerceptionConfig(), cameras, thermal)
    frames = cell.step(10.0, robot_at(model, task, 10.0))
    q = task.evaluate(10.0)[0]
    centres, radii, links = model.link_spheres(q)
    result = without.process(frames.depth_mm, np.column_stack([centres, radii]), links, 10.0,
                             frames.temperature_c["thermal"])  # fmt: skip
    assert result.closest is not None and result.closest_temperature_c is None  # unverifiable


def _patch_facing(frame, camera, point, width_m, height_m):
    """`frame` with a flat patch (width x height) facing the camera at a cell point: what
    one camera sees of a hand whose arm it cannot see (no other camera sees any of it)."""
    in_camera = np.linalg.inv(camera.pose_cell_from_camera) @ np.append(point, 1.0)
    k = camera.intrinsics
    z = in_camera[2]
    u, v = k.cx + k.fx * in_camera[0] / z, k.cy + k.fy * in_camera[1] / z
    half_u, half_v = width_m * k.fx / z / 2, height_m * k.fy / z / 2
    painted = frame.copy()
    rows = slice(round(v - half_v), round(v + half_v))
    painted[rows, round(u - half_u) : round(u + half_u)] = round(z * 1000)
    return painted


@pytest.mark.parametrize(
    ("gap_m", "size_m", "eps_fragment", "found"),
    [
        (0.2, (0.05, 0.12), 8, True),  # part of a hand, alone, beside the robot
        (1.0, (0.05, 0.12), 8, False),  # the same 1 m away: not a person candidate
        (0.2, (0.03, 0.03), 8, False),  # two or so voxels: what the self-filter leaves
        (0.2, (0.05, 0.12), 40, False),  # fragments off: too small to be anyone
    ],
)
def test_a_hand_seen_alone_counts_only_beside_the_robot(setup, gap_m, size_m, eps_fragment,
                                                          found):  # fmt: skip
    cameras, thermal, geometry, spheres, links, *_ = setup
    pipeline = PerceptionPipeline(PerceptionConfig(eps_fragment=eps_fragment), cameras, thermal)
    camera = cameras["kinect"]
    eye = camera.pose_cell_from_camera[:3, 3]
    sphere = spheres[np.argmin(np.linalg.norm(spheres[:, :3] - eye, axis=1) - spheres[:, 3])]
    towards_eye = (eye - sphere[:3]) / np.linalg.norm(eye - sphere[:3])
    hand = sphere[:3] + towards_eye * (sphere[3] + gap_m)
    frames = Workcell(None, seed=12).step(0.0, geometry)
    depth = dict(frames.depth_mm, kinect=_patch_facing(frames.depth_mm["kinect"], camera, hand,
                                                         *size_m))  # fmt: skip
    result = pipeline.process(depth, spheres, links, 0.0)
    if not found:
        assert result.closest is None and result.clusters == ()
        return
    assert result.closest.distance_m == pytest.approx(gap_m, abs=0.03)
    (fragment,) = result.clusters
    assert 8 <= len(fragment.points) < PerceptionConfig().eps_worker, len(fragment.points)


class _Leaning:
    """A worker standing at the +y edge of the table, leaning in, the right hand at `hand`:
    into the robot's feeder lane, where the robot stood when the backgrounds were fitted."""

    dims = BodyDimensions()

    def __init__(self, hand) -> None:
        hand = np.asarray(hand, dtype=float)
        shoulder = np.array([0.11, 0.88, 0.58])
        reach = (hand - shoulder) / np.linalg.norm(hand - shoulder)
        wrist = hand - 0.076 * reach
        self._pose = BodyPose.from_dict({
            "head": [0.30, 0.86, 0.78], "neck": [0.30, 0.89, 0.64],
            "sternum": [0.30, 0.95, 0.50], "pelvis": [0.30, 1.05, 0.15],
            "l_shoulder": [0.49, 0.90, 0.58], "l_elbow": [0.52, 0.93, 0.27],
            "l_wrist": [0.53, 0.93, 0.02], "l_hand": [0.53, 0.93, -0.05],
            "r_shoulder": shoulder, "r_elbow": wrist - 0.255 * reach + [0.0, 0.0, -0.05],
            "r_wrist": wrist, "r_hand": hand,
        })  # fmt: skip

    def pose_at(self, t: float) -> BodyPose:
        return self._pose

    def truth_at(self, t: float):
        return NO_REACH


HAND_IN_THE_FEEDER_LANE = (0.20, 0.35, 0.40)


def _distances_as_the_robot_returns(pipeline, cell, times):
    """(t, perceived, true closest distance, points seen within 12 cm of the hand) as the
    robot comes back to pick in the lane."""
    model, task = sia5d(), default_sia5d_task()
    out = []
    for t in times:
        centres, radii, links = model.link_spheres(task.evaluate(float(t))[0])
        frames = cell.step(float(t), robot_at(model, task, float(t)))
        result = pipeline.process(frames.depth_mm, np.column_stack([centres, radii]), links,
                                  float(t))  # fmt: skip
        perceived = np.inf if result.closest is None else result.closest.distance_m
        points = np.vstack([c.points for c in result.clusters] or [np.zeros((0, 3))])
        near = int((np.linalg.norm(points - HAND_IN_THE_FEEDER_LANE, axis=1) < 0.12).sum())
        out.append((float(t), perceived, frames.truth.min_distance_m, near))
    return out


def test_a_hand_behind_where_the_robot_stood_at_the_fit_is_seen():
    """The robot stood in the feeder lane while the backgrounds were fitted. Taken for the
    background, it left both cameras blind behind it: most of this hand went unseen, and
    the rest was further away than the hand was, up to contact (at 7 s: 0.113 m for
    -0.004 m)."""
    pipeline = PerceptionPipeline(PerceptionConfig(), commissioned_cameras())
    cell = Workcell(_Leaning(HAND_IN_THE_FEEDER_LANE), seed=3)
    seen = _distances_as_the_robot_returns(pipeline, cell, np.arange(6.0, 7.01, 0.2))
    for t, perceived, true, near in seen:
        assert perceived - true < 0.06, f"t = {t:.1f} s: {perceived:.3f} m for {true:.3f} m"
        # The robot taken for background, a third of this was seen (27 to 63 points).
        assert near >= 75, f"t = {t:.1f} s: {near} points of the hand seen"


def test_a_hand_behind_where_the_robot_stood_is_never_learned_as_background():
    """Sensor fusion fitted the backgrounds with the worker already leaning in behind the
    robot: as the robot moves off, the hand it uncovers stays foreground (the rest of the
    worker is within reach of it), however long it stays."""
    model, task = sia5d(), default_sia5d_task()
    start = robot_at(model, task, 0.0)
    empty = Workcell(None, seed=4)
    home = depth_cameras(empty.rig, [empty.step(i / 30, start) for i in range(12)], start)
    pipeline = PerceptionPipeline(PerceptionConfig(), home)
    cell = Workcell(_Leaning(HAND_IN_THE_FEEDER_LANE), seed=3)
    seen = _distances_as_the_robot_returns(pipeline, cell, np.arange(0.0, 7.01, 1 / 15))
    for t, perceived, true, near in seen:
        if t >= 6.0:
            assert perceived - true < 0.06, f"t = {t:.1f} s: {perceived:.3f} m for {true:.3f} m"
            assert near >= 75, f"t = {t:.1f} s: {near} points of the hand seen"


def test_what_the_robot_uncovers_is_not_learned_where_someone_was_just_seen(monkeypatch):
    """The worker leaning in behind where the robot stood at the fit is seen, then no
    longer (stepped out of every camera's view, or left): for 10 s nothing the robot
    uncovers within reach (1 m) of where they were is learned; then it is."""
    model, task = sia5d(), default_sia5d_task()
    start = robot_at(model, task, 0.0)
    empty = Workcell(None, seed=4)
    home = depth_cameras(empty.rig, [empty.step(i / 30, start) for i in range(12)], start)
    pipeline = PerceptionPipeline(PerceptionConfig(), home)
    learned_points = []  # (t, points) of each background learned

    def spy(background, pixels, readings):
        camera = home[background.camera_id]
        image = np.zeros(background.shape, np.uint16)
        image.reshape(-1)[pixels] = np.median(readings, axis=0).astype(np.uint16)
        learned_points.append(
            (
                now,
                pixels_to_cell_points(
                    image, image > 0, camera.intrinsics, camera.pose_cell_from_camera
                ),
            )
        )
        return learn(background, pixels, readings)

    learn = BackgroundModel.learn
    monkeypatch.setattr(BackgroundModel, "learn", spy)
    leaning = Workcell(_Leaning(HAND_IN_THE_FEEDER_LANE), seed=3)
    centres, radii, links = model.link_spheres(task.evaluate(0.0)[0])
    seen = pipeline.process(leaning.step(0.0, start).depth_mm, np.column_stack([centres, radii]),
                            links, 0.0)  # the worker, the robot still at home  # fmt: skip
    worker = np.vstack([c.points for c in seen.clusters])
    low, high = worker.min(axis=0) - 1.0, worker.max(axis=0) + 1.0
    for now in np.arange(0.5, 15.5, 0.5):
        centres, radii, links = model.link_spheres(task.evaluate(float(now))[0])
        frames = empty.step(float(now), robot_at(model, task, float(now)))
        pipeline.process(frames.depth_mm, np.column_stack([centres, radii]), links, float(now))
    near = {t: int(((p >= low) & (p <= high)).all(axis=1).sum()) for t, p in learned_points}
    assert not any(n for t, n in near.items() if t <= 10.0), near
    assert sum(n for t, n in near.items() if t > 10.0) > 1000, near


def test_nothing_near_a_worker_taken_for_a_decoy_is_learned(monkeypatch):
    """The worker leaning in behind where the robot stood holds still, and the detector
    takes them for a decoy check after check: what the robot uncovers within their reach
    is not learned, whatever the verdict."""
    model, task = sia5d(), default_sia5d_task()
    start = robot_at(model, task, 0.0)
    empty = Workcell(None, seed=4)
    home = depth_cameras(empty.rig, [empty.step(i / 30, start) for i in range(12)], start)
    verdicts = VerdictBook(confirmations=1)
    pipeline = PerceptionPipeline(PerceptionConfig(), home, verdicts=verdicts)
    learned_points = []

    def spy(background, pixels, readings):
        camera = home[background.camera_id]
        image = np.zeros(background.shape, np.uint16)
        image.reshape(-1)[pixels] = np.median(readings, axis=0).astype(np.uint16)
        learned_points.append(pixels_to_cell_points(image, image > 0, camera.intrinsics,
                                                    camera.pose_cell_from_camera))  # fmt: skip
        return learn(background, pixels, readings)

    learn = BackgroundModel.learn
    monkeypatch.setattr(BackgroundModel, "learn", spy)
    leaning = Workcell(_Leaning(HAND_IN_THE_FEEDER_LANE), seed=3)
    worker = None
    for t in np.arange(0.0, 8.0, 0.25):
        centres, radii, links = model.link_spheres(task.evaluate(float(t))[0])
        frames = leaning.step(float(t), robot_at(model, task, float(t)))
        result = pipeline.process(frames.depth_mm, np.column_stack([centres, radii]), links,
                                  float(t))  # fmt: skip
        for cluster in result.clusters:  # a decoy, says the detector
            verdicts.record(cluster.cluster_id, 0.0, float(t), len(cluster.points))
        if worker is None:
            worker = np.vstack([c.points for c in result.clusters])
    assert any(c.label == "not_person" for c in result.clusters)
    low, high = worker.min(axis=0) - 1.0, worker.max(axis=0) + 1.0
    near = sum(int(((p >= low) & (p <= high)).all(axis=1).sum()) for p in learned_points)
    assert near == 0 and sum(len(p) for p in learned_points) > 1000  # elsewhere it is


def test_a_frame_set_of_no_finite_time_is_perceived_and_remembers_nothing(setup):
    cameras, thermal, geometry, spheres, links, *_ = setup
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal)
    frames = Workcell(ProceduralEpisodes(3), seed=13, decoys=False).step(10.0, geometry)
    for t in (10.0, float("nan"), float("inf")):
        pipeline.process(frames.depth_mm, spheres, links, t)
    assert all(abs(k[0] - 10) <= 1 for k in pipeline._people_seen)


def test_the_robots_pixels_are_those_whose_reading_lies_within_its_padded_spheres():
    """Only the image rectangles the spheres project into are tested: the same pixels as
    testing every reading of the frame."""
    model, task = sia5d(), default_sia5d_task()
    cell = Workcell(None, seed=4)
    specs = [s for s in cell.rig if s.kind == "depth"]
    for t in np.linspace(0.0, task.period, 6, endpoint=False):
        robot = robot_at(model, task, float(t))
        frames = cell.step(float(t), robot)
        for spec in specs:
            depth = frames.depth_mm[spec.camera_id]
            shown = depth != 0
            points = pixels_to_cell_points(depth, shown, spec.intrinsics,
                                           spec.pose_cell_from_camera)  # fmt: skip
            every = np.zeros(depth.shape, bool)
            every.reshape(-1)[np.flatnonzero(shown)] = ~remove_robot_points(
                points, robot.link_spheres, 0.04
            )
            found = robot_pixels(depth, spec.intrinsics, spec.pose_cell_from_camera,
                                 robot.link_spheres, 0.04)  # fmt: skip
            assert every.sum() > 1000 and np.array_equal(found, every), spec.camera_id


def test_the_decoy_guard_covers_the_s_of_someone_still_beside_the_robot_at_full_speed():
    """Within the guard a cluster shown not a person still counts: a worker holding still,
    whom the detector misses check after check, must count wherever S could reach them."""
    from services.safety_fis.monitor import MonitorConfig

    config = MonitorConfig()
    p = config.separation
    still = p.b + p.c + p.z_s + p.z_r + config.robot_max_speed_m_s * p.t_r
    assert PerceptionConfig().decoy_guard_m >= still  # 0.4 m until the guard was raised
