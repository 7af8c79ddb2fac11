"""Depth segmentation: background model, eq. 11 subtraction, cell points, voxel downsampling.

Simulated frames come from the workcell simulator (an empty cell with the robot at q = 0 for
the background); ground truth for the worker is the same frame rendered without the worker,
with the same sensor noise. Real Kinect frames come from ../shared/data/kinect_pcl/.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from common.camera import CameraIntrinsics
from common.messages import CameraInfo
from common.robot_model import sia5d
from services.sensor_fusion import voxel_kernels
from services.sensor_fusion.segmentation import (
    _KEY_BITS,
    _KEY_HALF,
    BackgroundModel,
    _voxel_cells,
    foreground_mask,
    in_voxels_of,
    pixels_to_cell_points,
    unseen_background_fraction,
    voxel_downsample,
)
from services.workcell_sim.cameras import default_camera_rig
from services.workcell_sim.motion import ProceduralEpisodes
from services.workcell_sim.world import RobotGeometry, Workcell

EPS_BS_M = 0.03
FIT_FRAMES = 20
DEPTH_CAMERAS = ("kinect", "realsense")
KINECT_PCL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kinect_pcl"
RANGES_M = {cam.camera_id: cam.max_range_m for cam in default_camera_rig()}


def robot_at_home() -> RobotGeometry:
    model = sia5d()
    q = np.zeros(model.n_joints)
    centres, radii, _ = model.link_spheres(q)
    return RobotGeometry(np.column_stack([centres, radii]), model.link_transforms(q)[1:, :3, 3])


@pytest.fixture(scope="module")
def robot() -> RobotGeometry:
    return robot_at_home()


@pytest.fixture(scope="module")
def backgrounds(robot: RobotGeometry) -> dict[str, BackgroundModel]:
    cell = Workcell(None, seed=3)
    frames = [cell.step(i / 30, robot).depth_mm for i in range(FIT_FRAMES)]
    return {
        cam: BackgroundModel.fit([f[cam] for f in frames], cam, max_range_m=RANGES_M[cam])
        for cam in DEPTH_CAMERAS
    }


def largest_blob(mask: np.ndarray) -> int:
    count, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    return int(stats[1:, cv2.CC_STAT_AREA].max()) if count > 1 else 0


# ---------------------------------------------------------------------------------------------
# Simulated frames against ground truth
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("camera", DEPTH_CAMERAS)
def test_empty_cell_with_fresh_noise_has_no_foreground(camera, backgrounds, robot):
    cell = Workcell(None, seed=11)  # another seed: noise the background never saw
    background = backgrounds[camera]
    pixels = background.shape[0] * background.shape[1]
    worst_count, worst_blob = 0, 0
    for i in range(30):
        depth = cell.step(2.0 + i / 30, robot).depth_mm[camera]
        mask = foreground_mask(depth, background, EPS_BS_M)
        worst_count = max(worst_count, int(mask.sum()))
        worst_blob = max(worst_blob, largest_blob(mask))
    # Isolated noise pixels at most: 0.01 % of the image, and nothing a cluster could grow from.
    assert worst_count <= 1e-4 * pixels
    assert worst_blob <= 1


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("camera", DEPTH_CAMERAS)
def test_worker_is_foreground(camera, seed, backgrounds, robot):
    t = 10.0  # the procedural worker is at the table
    with_worker = Workcell(ProceduralEpisodes(seed), seed=7).step(t, robot)
    # Same seed and call sequence: the same noise draws, so the difference is the worker alone.
    without = Workcell(None, seed=7).step(t, robot)
    assert with_worker.truth.worker_present
    seen = with_worker.depth_mm[camera].astype(np.int32)
    empty = without.depth_mm[camera].astype(np.int32)
    worker = (seen > 0) & ((empty == 0) | (seen < empty))
    assert worker.sum() > 1000, "the worker must be in view for this test to mean anything"
    mask = foreground_mask(with_worker.depth_mm[camera], backgrounds[camera], EPS_BS_M)
    recall = (mask & worker).sum() / worker.sum()
    false_positives = (mask & ~worker).sum()
    assert recall > 0.95
    assert false_positives <= 0.005 * worker.sum()


def test_unknown_background_and_invalid_readings():
    frames = np.full((4, 6, 8), 2000, dtype=np.uint16)
    frames[:, :, :3] = 0  # never valid during the fit: nothing there (out of range, say)
    background = BackgroundModel.fit(frames, "cam", max_range_m=4.0, hole_fill_px=0)
    depth = np.full((6, 8), 2000, dtype=np.uint16)
    depth[:, :3] = 0
    depth[0, 0] = 3500  # appeared where there was nothing, within range: foreground
    depth[1, 0] = 4500  # beyond the camera's range: not
    depth[2, 5] = 1500  # 0.5 m in front of the background: foreground
    depth[3, 5] = 1985  # 15 mm in front: noise, not foreground
    depth[4, 6] = 0  # no reading: never foreground
    mask = foreground_mask(depth, background, EPS_BS_M)
    assert mask[0, 0] and mask[2, 5]
    assert not mask[1, 0] and not mask[3, 5] and not mask[4, 6]
    assert mask.sum() == 2
    # Column 2 borders the known background: a reading there is judged against its neighbour.
    depth[5, 2] = 2000
    assert not foreground_mask(depth, background, EPS_BS_M)[5, 2]


def test_foreground_mask_rejects_wrong_frames(backgrounds):
    background = backgrounds["kinect"]
    with pytest.raises(ValueError, match="uint16"):
        foreground_mask(np.zeros((424, 512), np.float32), background, EPS_BS_M)
    with pytest.raises(ValueError, match="kinect"):
        foreground_mask(np.zeros((360, 640), np.uint16), background, EPS_BS_M)


# ---------------------------------------------------------------------------------------------
# Real Kinect frames
# ---------------------------------------------------------------------------------------------


def silhouette_distance(median_mm: np.ndarray) -> np.ndarray:
    """Pixel distance to the nearest depth discontinuity (3x3 range > 25 mm) of the background."""
    kernel = np.ones((3, 3), np.uint8)
    high = cv2.dilate(np.nan_to_num(median_mm, nan=0.0), kernel)
    low = cv2.erode(np.nan_to_num(median_mm, nan=65535.0), kernel)
    edges = (high - low) > 25.0
    return cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 5)


def test_real_kinect_noise_and_holes_give_no_foreground():
    paths = sorted(KINECT_PCL.glob("*.tif*"))
    if len(paths) < 3:
        pytest.skip(f"real Kinect frames not found in {KINECT_PCL}")
    frames = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in paths[:3]]
    assert all(f is not None and f.dtype == np.uint16 for f in frames)
    pixels = frames[0].size
    for left_out in range(3):
        fit = [f for i, f in enumerate(frames) if i != left_out]
        background = BackgroundModel.fit(fit, "kinect_pcl")
        mask = foreground_mask(frames[left_out], background, EPS_BS_M)
        # The three captures are 0.25 s apart from a camera that moves: object silhouettes
        # shift by up to ~12 px between them (real parallax, not noise), so the band along
        # the background's depth edges is excluded. Everywhere else (~83 % of the image,
        # holes and their flickering borders included) real noise must give no foreground.
        away = silhouette_distance(background.median_mm) >= 12.0
        assert away.mean() > 0.8
        assert (mask & away).sum() <= 5e-4 * pixels
        assert largest_blob(mask & away) <= 100
        assert not (mask & (frames[left_out] == 0)).any()
        assert mask.mean() < 0.02


@pytest.mark.parametrize("camera", DEPTH_CAMERAS)
def test_unseen_background_tells_a_blind_camera_from_a_busy_cell(camera, backgrounds, robot):
    background = backgrounds[camera]
    busy = Workcell(ProceduralEpisodes(1), seed=7)
    shares = [unseen_background_fraction(busy.step(10.0 + i / 30, robot).depth_mm[camera],
                                         background) for i in range(10)]  # fmt: skip
    # The worker hides part of the background (nearer): that is seen, not unseen.
    assert max(shares) < 0.15, shares
    depth = busy.step(11.0, robot).depth_mm[camera]
    assert unseen_background_fraction(np.zeros_like(depth), background) == 1.0
    tenfold = np.minimum(depth.astype(np.uint32) * 10, 65535).astype(np.uint16)
    assert unseen_background_fraction(tenfold, background) > 0.95
    half = depth.copy()
    half[:, : depth.shape[1] // 2] = 0  # half the image without a reading
    assert 0.4 < unseen_background_fraction(half, background) < 0.6
    with pytest.raises(ValueError, match="background"):
        unseen_background_fraction(depth[:, :-1], background)


# ---------------------------------------------------------------------------------------------
# Persistence
# ---------------------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path, backgrounds):
    background = backgrounds["kinect"]
    path = tmp_path / "kinect_background"  # no suffix: saved under exactly this name
    background.save(path)
    loaded = BackgroundModel.load(path, camera_id="kinect", shape=(424, 512))
    assert loaded.camera_id == "kinect" and loaded.shape == background.shape
    for name in ("median_mm", "noise_mm", "valid_fraction", "reference_mm"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(background, name))
    assert loaded.max_range_mm == background.max_range_mm
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # written aside, renamed in
    depth = Workcell(ProceduralEpisodes(1), seed=5).step(10.0, robot_at_home()).depth_mm["kinect"]
    np.testing.assert_array_equal(
        foreground_mask(depth, loaded, EPS_BS_M), foreground_mask(depth, background, EPS_BS_M)
    )


def test_load_rejects_other_camera_shape_version_and_foreign_files(tmp_path, backgrounds):
    path = tmp_path / "bg.npz"
    backgrounds["kinect"].save(path)
    with pytest.raises(ValueError, match="realsense"):
        BackgroundModel.load(path, camera_id="realsense")
    with pytest.raises(ValueError, match="shape"):
        BackgroundModel.load(path, shape=(360, 640))
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["header"]))
    header["version"] = 99
    arrays["header"] = np.array(json.dumps(header))
    future = tmp_path / "future.npz"
    np.savez(future, **arrays)
    with pytest.raises(ValueError, match="version 99"):
        BackgroundModel.load(future)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, depth=np.zeros(3))
    with pytest.raises(ValueError, match="not a background model"):
        BackgroundModel.load(foreign)


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------


def _camera_info(pose: np.ndarray) -> CameraInfo:
    return CameraInfo(
        cell="test", seq=1, stamp_ns=1, source_stamp_ns=1, camera="kinect", kind="depth",
        model="Kinect v2-like", width=512, height=424, fx=365.0, fy=366.0, cx=255.5, cy=211.5,
        pose_cell_from_camera=pose, min_range_m=0.5, max_range_m=4.5, rate_hz=30.0,
    )  # fmt: skip


def test_camera_info_refuses_a_pose_that_is_no_rigid_motion():
    pose = np.eye(4)
    pose[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    pose[:3, 3] = (1.0, -2.0, 2.5)
    _camera_info(pose)
    for what, change in (
        ("rotation", lambda p: p[:3, :3].__imul__(3.0)),  # a scaled rotation
        ("rotation", lambda p: p[:3, 0].__imul__(-1.0)),  # a mirror
        ("millimetres", lambda p: p[:3, 3].__imul__(1000.0)),  # the translation in mm
        ("last row", lambda p: p[3].__setitem__(0, 0.5)),
    ):
        bad = pose.copy()
        change(bad)
        with pytest.raises(ValueError, match=what):
            _camera_info(bad)


def test_intrinsics_from_camera_info():
    info = CameraInfo(
        cell="test", seq=1, stamp_ns=1, source_stamp_ns=1, camera="kinect", kind="depth",
        model="Kinect v2-like", width=512, height=424, fx=365.0, fy=366.0, cx=255.5, cy=211.5,
        pose_cell_from_camera=np.eye(4), min_range_m=0.5, max_range_m=4.5, rate_hz=30.0,
    )  # fmt: skip
    intrinsics = CameraIntrinsics.from_camera_info(info)
    assert intrinsics == CameraIntrinsics(512, 424, 365.0, 366.0, 255.5, 211.5)
    rx, ry = intrinsics.ray_factors()
    assert rx.shape == (512,) and ry.shape == (424,)
    assert intrinsics.ray_factors()[0] is rx  # cached


def test_pixels_to_cell_points_hand_computed_pixel():
    intrinsics = CameraIntrinsics(8, 6, fx=100.0, fy=200.0, cx=3.5, cy=2.5)
    # Camera at (1, 2, 3), optical axis along cell +x, image x along cell -y, image y along -z.
    pose = np.eye(4)
    pose[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    pose[:3, 3] = [1.0, 2.0, 3.0]
    depth = np.zeros((6, 8), np.uint16)
    depth[4, 6] = 2000  # u = 6, v = 4, z = 2 m
    depth[1, 1] = 1500  # a reading outside the mask
    mask = np.zeros((6, 8), bool)
    mask[4, 6] = True
    mask[0, 0] = True  # masked but no reading: dropped
    points = pixels_to_cell_points(depth, mask, intrinsics, pose)
    # Optical frame: x = (6 - 3.5) / 100 * 2 = 0.05, y = (4 - 2.5) / 200 * 2 = 0.015, z = 2.
    expected = np.array([[1.0 + 2.0, 2.0 - 0.05, 3.0 - 0.015]])
    assert points.dtype == np.float32 and points.shape == (1, 3)
    np.testing.assert_allclose(points, expected, atol=1e-6)


def test_pixels_to_cell_points_matches_simulator_back_projection():
    camera = default_camera_rig()[0]
    rng = np.random.default_rng(0)
    depth = rng.integers(500, 4500, size=camera.intrinsics.shape).astype(np.uint16)
    mask = rng.random(camera.intrinsics.shape) < 0.1
    points = pixels_to_cell_points(
        depth, mask, camera.intrinsics,
        camera.pose_cell_from_camera,
    )  # fmt: skip
    expected = camera.back_project(depth * 1e-3)[mask]
    np.testing.assert_allclose(points, expected, atol=2e-5)


def brute_force_voxels(points: np.ndarray, voxel_m: float) -> dict[tuple, np.ndarray]:
    groups: dict[tuple, list] = {}
    for p in points.astype(np.float64):
        key = tuple(int(k) for k in np.floor(p / voxel_m))
        groups.setdefault(key, []).append(p)
    return {k: np.mean(v, axis=0) for k, v in groups.items()}


@pytest.mark.parametrize("voxel_m", [0.01, 0.05, 0.1])
def test_voxel_downsample_matches_brute_force(voxel_m):
    rng = np.random.default_rng(4)
    points = rng.uniform(-0.7, 1.3, size=(3000, 3)).astype(np.float32)
    points[:500] = points[0]  # a heavily occupied voxel
    result = voxel_downsample(points, voxel_m)
    reference = brute_force_voxels(points, voxel_m)
    assert result.dtype == np.float32 and len(result) == len(reference)
    expected = np.array(sorted(reference.values(), key=lambda p: tuple(np.floor(p / voxel_m))))
    got = np.array(sorted(result, key=lambda p: tuple(np.floor(p.astype(np.float64) / voxel_m))))
    np.testing.assert_allclose(got, expected, atol=1e-6)


@pytest.mark.parametrize("spread_m", [0.3, 60.0])  # dense bincount path, sorted path
def test_voxel_downsample_paths_give_sorted_means(spread_m):
    rng = np.random.default_rng(5)
    points = rng.uniform(0.0, spread_m, size=(4000, 3))
    points[:300] = points[7]
    result = voxel_downsample(points, 0.02)
    reference = brute_force_voxels(points, 0.02)
    expected = np.array([reference[key] for key in sorted(reference)])  # (i, j, k) order
    np.testing.assert_allclose(result, expected, atol=1e-5)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_voxel_downsample_equals_the_numpy_formulation_bit_for_bit(dtype):
    # Perception's points, and so the closed-loop proof, must not change with the kernels.
    rng = np.random.default_rng(6)
    for spread_m in (0.05, 0.4, 1.5, 60.0):  # dense grids of every size, and the sorted path
        points = (rng.normal(0.0, spread_m, size=(5000, 3)) + np.array([0.4, -0.3, 0.9])).astype(
            dtype
        )
        points[:400] = points[3]
        for voxel_m in (0.01, 0.02, 0.05):
            compiled = voxel_downsample(points, voxel_m)
            reference = voxel_downsample(points, voxel_m, compiled=False)
            assert compiled.dtype == reference.dtype == np.float32
            np.testing.assert_array_equal(compiled, reference)


def test_the_dense_and_the_hashed_kernels_give_the_same_means():
    # Which kernel a cloud takes depends on its voxels per point: both must give the same.
    rng = np.random.default_rng(9)
    for spread_m in (0.1, 0.3, 0.6):  # about 1, 12 and 100 voxels of 2 cm per point
        points = rng.uniform(0.0, spread_m, size=(2000, 3)).astype(np.float32)
        cells, low, extent = _voxel_cells(points, 0.02, True)
        dense = voxel_kernels.dense_voxel_means(points, cells, low, extent)
        hashed = voxel_kernels.sparse_voxel_means(points, cells, _KEY_BITS, _KEY_HALF)
        np.testing.assert_array_equal(dense, hashed)


def test_voxel_downsample_edge_cases():
    assert voxel_downsample(np.zeros((0, 3)), 0.1).shape == (0, 3)
    single = voxel_downsample(np.array([[0.3, -0.2, 1.0]]), 0.1)
    np.testing.assert_allclose(single, [[0.3, -0.2, 1.0]], atol=1e-7)
    with pytest.raises(ValueError):
        voxel_downsample(np.zeros((2, 3)), 0.0)
    for compiled in (True, False):
        with pytest.raises(ValueError, match="too far"):
            far = np.array([[0.0, 0.0, 0.0], [2000.0, 0.0, 0.0]])
            voxel_downsample(far, 0.001, compiled=compiled)
    with pytest.raises(ValueError, match="too far"):
        voxel_downsample(np.array([[0.0, np.nan, 0.0]]), 0.01)


@pytest.mark.parametrize("spread_m", [0.3, 60.0])  # the boolean grid, the sorted keys
def test_in_voxels_of_is_membership_of_the_voxel_keys(spread_m):
    rng = np.random.default_rng(8)
    others = rng.uniform(0.0, spread_m, size=(3000, 3)).astype(np.float32)
    near = others[:400] + rng.normal(0.0, 0.01, size=(400, 3)).astype(np.float32)
    beyond = rng.uniform(-spread_m, 2 * spread_m, size=(600, 3))  # also outside the grid
    points = np.vstack([others[400:800], near, beyond])
    voxel_m = 0.02
    keys = {tuple(k) for k in np.floor(others.astype(np.float64) / voxel_m).astype(int)}
    expected = [tuple(k) in keys for k in np.floor(points / voxel_m).astype(int)]
    found = in_voxels_of(points, others, voxel_m)
    assert found.dtype == bool and found[:400].all()
    assert found.tolist() == expected and 0 < found[400:].sum() < 1000


def test_in_voxels_of_edge_cases():
    assert in_voxels_of(np.zeros((0, 3)), np.ones((4, 3)), 0.1).shape == (0,)
    assert not in_voxels_of(np.ones((2, 3)), np.zeros((0, 3)), 0.1).any()
    with pytest.raises(ValueError):
        in_voxels_of(np.ones((2, 3)), np.ones((2, 3)), 0.0)
    with pytest.raises(ValueError, match="too far"):
        in_voxels_of(np.array([[0.0, np.nan, 0.0]]), np.ones((2, 3)), 0.01)


def test_where_the_robot_stood_a_reading_beyond_its_surface_is_foreground_even_once_learned():
    """A 4 x 4 robot at 1 m in front of a wall at 3 m: its pixels are hidden, a reading
    beyond it is foreground (it moved off: who is there is not known), and so is a reading
    beyond what was learned there (a part on the feeder, taken away)."""
    depth = np.full((8, 8), 3000, np.uint16)
    depth[2:6, 2:6] = 1000
    robot = np.zeros((5, 8, 8), bool)
    robot[:, 2:6, 2:6] = True
    background = BackgroundModel.fit([depth] * 5, "c", robot_pixels=robot)
    assert background.hidden[2:6, 2:6].all() and background.hidden.sum() == 16
    assert not foreground_mask(depth, background).any()  # the robot still there
    uncovered = np.full((8, 8), 3000, np.uint16)
    assert foreground_mask(uncovered, background)[3, 3]
    pixels = np.flatnonzero(background.hidden)
    part = background.learn(pixels, np.full((3, 16), 2000, np.uint16))  # a part at 2 m
    assert part.learned.sum() == 16 and part.unlearned.sum() == 0
    at_two = depth.copy()
    at_two[2:6, 2:6] = 2000
    assert not foreground_mask(at_two, part).any()
    assert foreground_mask(uncovered, part)[2:6, 2:6].all()  # the part gone: beyond it
    nearer = at_two.copy()
    nearer[3, 3] = 1500
    assert foreground_mask(nearer, part)[3, 3]
