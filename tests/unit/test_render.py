"""Tests of the workcell renderer, its sensor models, the camera rig and the scene layout."""

from __future__ import annotations

import numpy as np
import pytest

from common.geometry import (
    Capsules,
    Spheres,
    look_at,
    make_transform,
    points_to_capsules_distance,
    segment_segment_distance,
)
from services.workcell_sim.cameras import (
    CameraIntrinsics,
    CameraSpec,
    DepthNoise,
    ThermalNoise,
    default_camera_rig,
)
from services.workcell_sim.render import DepthRenderer, DepthSensor, ThermalSensor, render_full
from services.workcell_sim.scene import (
    WORKER_ID_BASE,
    DynamicScene,
    Material,
    ObjectClass,
    OrientedBoxes,
    Planes,
    ShapeSet,
    StaticScene,
    ToolBody,
    WorkerBody,
    build_static_scene,
    default_layout,
    merge_shapes,
    person_pose,
    region_of_point,
    robot_body_from_chain,
)

KINECT_NOISE = DepthNoise(sigma_const_m=0.0015, sigma_quad_per_m=0.0015)


def small_camera(
    kind: str = "depth",
    eye: tuple[float, float, float] = (0.0, 0.0, 0.0),
    target: tuple[float, float, float] = (1.0, 0.0, 0.0),
    noise: DepthNoise | ThermalNoise = KINECT_NOISE,
    min_range_m: float = 0.5,
    max_range_m: float = 4.5,
) -> CameraSpec:
    """An 80 x 60 camera with f = 60 px: cheap to render, pixel centres at integers."""
    intrinsics = CameraIntrinsics(80, 60, 60.0, 60.0, 39.5, 29.5)
    return CameraSpec(
        "test", kind, intrinsics, look_at(eye, target), min_range_m, max_range_m, 30.0, noise
    )


def spheres_only(centres, radii, first_id: int = 1000) -> ShapeSet:
    spheres = Spheres(np.asarray(centres, dtype=float), radii)
    return ShapeSet(spheres=spheres, sphere_ids=first_id + np.arange(len(spheres)))


def wall_at_x(x: float, object_id: int = 1) -> ShapeSet:
    return ShapeSet(planes=Planes([[x, 0.0, 0.0]], [[-1.0, 0.0, 0.0]]), plane_ids=[object_id])


def ray_sphere_depth(camera: CameraSpec, u: int, v: int, centre, radius: float) -> float:
    """Float64 reference: depth along the optical axis of pixel (u, v)'s first sphere hit."""
    ray = camera.rays_cell[v, u].astype(np.float64)
    offset = camera.position - np.asarray(centre)
    a, b, c = ray @ ray, 2.0 * ray @ offset, offset @ offset - radius**2
    return float((-b - np.sqrt(b * b - 4 * a * c)) / (2 * a))


# ---------------------------------------------------------------------------------------------
# Module-wide scene fixtures (built once: the default rig's static render is the slow part)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def static() -> StaticScene:
    return build_static_scene()


@pytest.fixture(scope="module")
def rig() -> dict[str, CameraSpec]:
    return {camera.camera_id: camera for camera in default_camera_rig()}


@pytest.fixture(scope="module")
def renderers(static, rig) -> dict[str, DepthRenderer]:
    return {camera_id: DepthRenderer(camera, static) for camera_id, camera in rig.items()}


def reaching_scene() -> tuple[DynamicScene, WorkerBody]:
    """A worker at the station reaching into box 3 with a tool, the robot over box 1."""
    layout = default_layout()
    capsules = person_pose(
        (*layout.worker_station_xy, layout.floor_z),
        layout.worker_yaw,
        lean_rad=0.3,
        right_hand_target=(0.70, -0.30, 0.10),
    )
    worker = WorkerBody.from_capsules(capsules, sleeves_rolled=True)
    joints = [[0, 0, 0], [0, 0, 0.34], [0.2, 0.0, 0.65], [0.45, 0.0, 0.45], [0.45, 0.0, 0.3]]
    robot = robot_body_from_chain(joints, [0.08, 0.07, 0.06, 0.05])
    drill_box = OrientedBoxes([[0.9, 0.4, 0.05]], [[0.08, 0.03, 0.05]], [np.eye(3)])
    drill = ToolBody(Capsules([[0.9, 0.4, 0.1]], [[0.9, 0.4, 0.2]], [0.02]), drill_box)
    return DynamicScene(robot, (worker,), (drill,)), worker


# ---------------------------------------------------------------------------------------------
# Camera models
# ---------------------------------------------------------------------------------------------


def test_default_rig_matches_the_reference_sensors(rig) -> None:
    kinect, realsense, thermal = rig["kinect"], rig["realsense"], rig["thermal"]
    assert kinect.intrinsics.shape == (424, 512)
    assert kinect.intrinsics.fov_deg == pytest.approx((70.6, 60.0), abs=1.0)
    assert (kinect.min_range_m, kinect.max_range_m) == (0.5, 4.5)
    assert realsense.intrinsics.fov_deg == pytest.approx((87.0, 58.0), abs=2.5)
    assert (realsense.min_range_m, realsense.max_range_m) == (0.3, 3.0)
    assert thermal.kind == "thermal" and thermal.intrinsics.shape == (288, 382)
    assert thermal.intrinsics.fov_deg == pytest.approx((38.0, 29.0), abs=0.5)
    # The thermal camera is rigidly 8 cm to the kinect's right, looking the same way.
    relative = kinect.pose_camera_from_cell @ thermal.pose_cell_from_camera
    np.testing.assert_allclose(relative, make_transform(np.eye(3), [0.08, 0, 0]), atol=1e-12)
    # The overhead camera looks straight down from 1.2 m above the box rims.
    np.testing.assert_allclose(realsense.pose_cell_from_camera[:3, 2], [0, 0, -1], atol=1e-12)
    assert realsense.position[2] == pytest.approx(1.2 + default_layout().box_size[2])


def test_projection_and_back_projection_round_trip(rig) -> None:
    camera = rig["kinect"]
    rng = np.random.default_rng(0)
    pixels = np.column_stack((rng.integers(0, 512, 20), rng.integers(0, 424, 20)))
    depth = np.zeros(camera.intrinsics.shape)
    depth[pixels[:, 1], pixels[:, 0]] = rng.uniform(0.6, 4.0, 20)
    points = camera.back_project(depth)[pixels[:, 1], pixels[:, 0]]
    uv, z = camera.project(points)
    np.testing.assert_allclose(uv, pixels, atol=1e-4)
    np.testing.assert_allclose(z, depth[pixels[:, 1], pixels[:, 0]], rtol=1e-6)
    behind_uv, behind_z = camera.project(camera.position - camera.pose_cell_from_camera[:3, 2])
    assert behind_z[0] < 0 and np.isnan(behind_uv).all()


# ---------------------------------------------------------------------------------------------
# Geometry of the renderer
# ---------------------------------------------------------------------------------------------


def test_sphere_renders_at_its_pixel_with_its_depth() -> None:
    camera = small_camera()
    centre, radius = (2.0, 0.3, -0.2), 0.15
    u, v = np.rint(camera.project([centre])[0][0]).astype(int).tolist()
    depth, ids = DepthRenderer(camera, wall_at_x(4.0)).render(spheres_only([centre], [radius]))
    assert ids[v, u] == 1000
    assert depth[v, u] == pytest.approx(ray_sphere_depth(camera, u, v, centre, radius), abs=1e-5)
    # The silhouette's area is that of the projected disc (f r / z)^2 pi, within 10 %.
    expected_area = np.pi * (60.0 * radius / np.linalg.norm(centre)) ** 2
    assert np.count_nonzero(ids == 1000) == pytest.approx(expected_area, rel=0.1)
    # Elsewhere the wall, 4 m along the optical axis.
    assert ids[0, 0] == 1 and depth[v, 79 - u] == pytest.approx(4.0, rel=1e-6)

    reading = DepthSensor(camera, np.random.default_rng(1)).measure(depth)
    sphere = (ids == 1000) & (reading > 0)
    error_mm = reading[sphere].astype(float) - 1000.0 * depth[sphere]
    sigma_mm = 1000.0 * float(KINECT_NOISE.sigma_m(depth[v, u]))
    assert abs(np.median(error_mm)) < sigma_mm
    assert np.all(np.abs(error_mm) < 6.0 * sigma_mm + 1.0)


@pytest.mark.parametrize(
    ("shapes", "expected_depth"),
    [
        # A capsule across the view: its near side; along the view: its rounded end.
        (ShapeSet(capsules=Capsules([[2, -1, 0]], [[2, 1, 0]], 0.1), capsule_ids=[7]), 1.9),
        (ShapeSet(capsules=Capsules([[2, 0, 0]], [[3, 0, 0]], 0.1), capsule_ids=[7]), 1.9),
        # A cylinder along the view: its flat end; across: its side.
        (ShapeSet(cylinders=Capsules([[2, 0, 0]], [[3, 0, 0]], 0.1), cylinder_ids=[7]), 2.0),
        (ShapeSet(cylinders=Capsules([[3, 0, 0]], [[2, 0, 0]], 0.1), cylinder_ids=[7]), 2.0),
        (ShapeSet(cylinders=Capsules([[2, 0, -1]], [[2, 0, 1]], 0.1), cylinder_ids=[7]), 1.9),
        # A box face, axis-aligned and turned 45 degrees about z (its edge comes first).
        (
            ShapeSet(boxes=OrientedBoxes([[2, 0, 0]], [[0.1, 0.1, 0.1]], [np.eye(3)]), box_ids=[7]),
            1.9,
        ),
        (
            ShapeSet(
                boxes=OrientedBoxes(
                    [[2, 0, 0]],
                    [[0.1, 0.1, 0.1]],
                    [
                        [
                            [np.sqrt(0.5), -np.sqrt(0.5), 0],
                            [np.sqrt(0.5), np.sqrt(0.5), 0],
                            [0, 0, 1],
                        ]
                    ],
                ),
                box_ids=[7],
            ),
            2.0 - 0.1 * np.sqrt(2.0),
        ),
    ],
)
def test_primitive_depths_on_the_optical_axis(shapes: ShapeSet, expected_depth: float) -> None:
    # An even-sized image has no pixel on the axis; this one is 81 x 61 for that reason.
    camera = CameraSpec(
        "axis",
        "depth",
        CameraIntrinsics(81, 61, 60.0, 60.0, 40.0, 30.0),
        look_at((0, 0, 0), (1, 0, 0)),
        0.5,
        4.5,
        30.0,
        KINECT_NOISE,
    )
    depth, ids = render_full(camera, shapes, clip=True)
    assert ids[30, 40] == 7
    assert depth[30, 40] == pytest.approx(expected_depth, abs=2e-6)


def test_capsule_hits_agree_with_segment_distances() -> None:
    """A pixel sees a capsule iff its ray passes within the radius of the capsule's axis."""
    camera = small_camera()
    rng = np.random.default_rng(4)
    a = rng.uniform([1.5, -0.8, -0.6], [3.0, 0.8, 0.6], (6, 3))
    b = a + rng.normal(0.0, 0.4, (6, 3))
    capsules = Capsules(a, b, rng.uniform(0.03, 0.2, 6))
    shapes = ShapeSet(capsules=capsules, capsule_ids=np.arange(1, 7))
    depth, ids = DepthRenderer(camera, ShapeSet()).render(shapes)

    rays = camera.rays_cell.reshape(-1, 3).astype(np.float64)
    origin = camera.position
    far_ends = origin + 10.0 * rays
    clearance = np.stack(
        [
            segment_segment_distance(origin, far_ends, capsules.a[k], capsules.b[k])
            - capsules.radii[k]
            for k in range(len(capsules))
        ],
        axis=1,
    )
    hit = ids.reshape(-1) > 0
    assert np.all(clearance[hit].min(axis=1) < 1e-4)
    assert np.all(hit[clearance.min(axis=1) < -1e-4])
    # Hit points lie on the surface of the capsule named in the id image.
    points = origin + depth.reshape(-1)[hit, None] * rays[hit]
    surface = points_to_capsules_distance(points, capsules)
    np.testing.assert_allclose(
        surface[np.arange(len(points)), ids.reshape(-1)[hit] - 1], 0, atol=2e-4
    )
    # And no capsule's surface passes nearer along the ray than the reported hit.
    assert np.all(surface.min(axis=1) > -2e-4)


def test_static_cache_plus_dynamic_equals_a_full_render(static, rig, renderers) -> None:
    dynamic, _ = reaching_scene()
    shapes = dynamic.shapes()
    everything = merge_shapes(static.shapes, shapes)
    for camera_id, camera in rig.items():
        depth, ids = renderers[camera_id].render(shapes)
        full_depth, full_ids = render_full(camera, everything)
        np.testing.assert_array_equal(depth, full_depth, err_msg=camera_id)
        # Ids may differ only where two primitives tie exactly in depth.
        assert np.mean(ids == full_ids) > 0.9999, camera_id
        # Outside the dirty rectangle the frame is the cached static image.
        v0, v1, u0, u1 = renderers[camera_id].last_dirty_rect
        outside = np.ones(depth.shape, dtype=bool)
        outside[v0:v1, u0:u1] = False
        np.testing.assert_array_equal(ids[outside], renderers[camera_id].static_ids[outside])


def random_primitives(rng: np.random.Generator, count: int) -> ShapeSet:
    """Spheres and capsules around a camera at the origin looking along +x: overlapping,
    grazing, straddling its plane, behind it, and ends on both sides of it."""
    centres = rng.uniform([-1.0, -1.5, -1.5], [4.0, 1.5, 1.5], (count, 3))
    ends = centres + rng.normal(0.0, 0.6, (count, 3))
    radii = rng.uniform(0.01, 0.5, count)
    return ShapeSet(
        spheres=Spheres(centres, radii),
        sphere_ids=1000 + np.arange(count),
        capsules=Capsules(centres[::-1], ends, radii),
        capsule_ids=2000 + np.arange(count),
    )


def test_compiled_kernels_draw_the_numpy_formulation_bit_for_bit() -> None:
    # The closed-loop proof rests on this: perception sees the same depths either way.
    camera = small_camera()
    rng = np.random.default_rng(8)
    drawn = 0
    for _ in range(60):
        shapes = random_primitives(rng, int(rng.integers(1, 12)))
        compiled = render_full(camera, shapes, clip=True, compiled=True)
        reference = render_full(camera, shapes, clip=True, compiled=False)
        np.testing.assert_array_equal(compiled[0], reference[0])
        np.testing.assert_array_equal(compiled[1], reference[1])
        drawn += np.count_nonzero(compiled[1])
    assert drawn > 60 * 80 * 60 * 0.2  # the scenes cover the image, not just a corner


def test_compiled_depth_readings_equal_the_numpy_reference() -> None:
    camera = small_camera()
    rng = np.random.default_rng(9)
    compiled = DepthSensor(camera, np.random.default_rng(4), compiled=True)
    reference = DepthSensor(camera, np.random.default_rng(4), compiled=False)
    for _ in range(20):
        depth, _ = render_full(camera, random_primitives(rng, 6), clip=True, compiled=True)
        got, expected = compiled.measure(depth), reference.measure(depth)
        np.testing.assert_array_equal(got, expected)
        assert 0 < np.count_nonzero(got) < got.size  # readings kept and readings lost


def test_dynamic_objects_occlude_the_static_scene_and_not_the_reverse(rig, renderers) -> None:
    camera, renderer = rig["realsense"], renderers["realsense"]
    above_box, under_table = (0.45, -0.30, 0.30), (0.45, 0.30, -0.30)
    depth, ids = renderer.render(spheres_only([above_box, under_table], [0.05, 0.05]))
    (ua, va), (ub, vb) = np.rint(camera.project([above_box, under_table])[0]).astype(int)
    assert ids[va, ua] == 1000
    expected = ray_sphere_depth(camera, ua, va, above_box, 0.05)
    assert expected == pytest.approx(camera.position[2] - above_box[2] - 0.05, abs=5e-3)
    assert depth[va, ua] == pytest.approx(expected, abs=1e-5)
    assert depth[va, ua] < renderer.static_depth[va, ua]
    # The sphere under the table top is hidden by it.
    assert 1001 not in ids
    assert ids[vb, ub] == renderer.static_ids[vb, ub]
    # Far from both spheres nothing changed.
    np.testing.assert_array_equal(depth[:, :100], renderer.static_depth[:, :100])


# ---------------------------------------------------------------------------------------------
# Depth sensor
# ---------------------------------------------------------------------------------------------


def test_readings_are_missing_out_of_range(rig, renderers) -> None:
    camera = rig["kinect"]
    # A ball 0.3 m in front of the lens, nearer than the 0.5 m minimum range.
    ball = camera.position + 0.3 * camera.pose_cell_from_camera[:3, 2]
    depth, _ = renderers["kinect"].render(spheres_only([ball], [0.05]))
    reading = DepthSensor(camera, np.random.default_rng(2)).measure(depth)
    assert reading.dtype == np.uint16
    out_of_range = (depth < camera.min_range_m) | (depth > camera.max_range_m)
    assert np.count_nonzero(depth < camera.min_range_m) > 100
    assert np.count_nonzero(~np.isfinite(depth)) > 1000  # the view above the horizon
    assert np.all(reading[out_of_range] == 0)
    in_range = ~out_of_range
    assert np.mean(reading[in_range] > 0) > 0.95
    assert reading[in_range].max() <= 1000 * camera.max_range_m + 200


def test_depth_jumps_lose_their_farther_side() -> None:
    camera = small_camera()
    shapes = spheres_only([(2.0, 0.0, 0.0)], [0.4])
    depth, ids = DepthRenderer(camera, wall_at_x(3.5)).render(shapes)
    reading = DepthSensor(camera, np.random.default_rng(3)).measure(depth)
    ball = ids == 1000
    beside_ball = np.zeros_like(ball)
    beside_ball[1:, :] |= ball[:-1, :]
    beside_ball[:-1, :] |= ball[1:, :]
    beside_ball[:, 1:] |= ball[:, :-1]
    beside_ball[:, :-1] |= ball[:, 1:]
    band = beside_ball & ~ball  # wall pixels touching the ball
    assert np.count_nonzero(band) > 50
    assert np.all(reading[band] == 0)
    # The ball's rim is steep enough to lose pixels too, but its inner part and the wall
    # away from it keep their readings.
    # Rays have a unit x component here, so their y, z components are angular offsets.
    offset = np.hypot(camera.rays_cell[..., 1], camera.rays_cell[..., 2])
    inner = ball & (offset < 0.7 * 0.4 / 2.0)
    assert np.count_nonzero(inner) > 50
    assert np.mean(reading[inner] > 0) > 0.97
    assert np.mean(reading[~ball & ~band] > 0) > 0.97


@pytest.mark.parametrize(
    "noise",
    [KINECT_NOISE, DepthNoise(sigma_const_m=0.0005, sigma_quad_per_m=0.01, dropout=0.0)],
    ids=["kinect", "d435"],
)
def test_depth_noise_grows_with_distance_as_modelled(noise: DepthNoise) -> None:
    for distance in (1.0, 2.5):
        camera = small_camera(noise=noise)
        depth, _ = DepthRenderer(camera, wall_at_x(distance)).render()
        reading = DepthSensor(camera, np.random.default_rng(5)).measure(depth)
        valid = reading > 0
        error_mm = reading[valid] - 1000.0 * depth[valid].astype(np.float64)
        sigma_mm = 1000.0 * float(noise.sigma_m(depth[valid]).mean())
        assert np.std(error_mm) == pytest.approx(np.sqrt(sigma_mm**2 + 1 / 12), rel=0.1)
        assert abs(np.mean(error_mm)) < 0.2 * sigma_mm + 0.1


def test_sensors_are_deterministic_for_a_seed(rig, renderers) -> None:
    dynamic, _ = reaching_scene()
    shapes = dynamic.shapes()
    labels = dynamic.labels(build_static_scene().labels)

    def frames(seed: int) -> list[np.ndarray]:
        rng = np.random.default_rng(seed)
        kinect = DepthSensor(rig["kinect"], rng)
        thermal = ThermalSensor(rig["thermal"], rng)
        depth, _ = renderers["kinect"].render(shapes)
        _, thermal_ids = renderers["thermal"].render(shapes)
        return [
            out
            for _ in range(3)
            for out in (kinect.measure(depth), thermal.measure(thermal_ids, labels.temperature_c))
        ]

    first, again, other = frames(11), frames(11), frames(12)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], other[0])
    assert not np.array_equal(first[1], other[1])
    # Successive frames of one sensor differ too.
    assert not np.array_equal(first[0], first[2])


# ---------------------------------------------------------------------------------------------
# Thermal sensor
# ---------------------------------------------------------------------------------------------


def test_thermal_image_orders_skin_cloth_table_and_hot_motors(static, rig, renderers) -> None:
    dynamic, worker = reaching_scene()
    labels = dynamic.labels(static.labels)
    _, ids = renderers["thermal"].render(dynamic.shapes())
    temperature = ThermalSensor(rig["thermal"], np.random.default_rng(0)).measure(
        ids, labels.temperature_c
    )
    assert temperature.dtype == np.float32 and temperature.shape == (288, 382)
    worker_ids = WORKER_ID_BASE + np.arange(len(worker.capsules))
    skin = np.isin(ids, worker_ids[worker.materials == Material.SKIN])
    cloth = np.isin(ids, worker_ids[worker.materials == Material.CLOTH])
    classes = labels.classes_of(ids)
    table = np.isin(ids, [o.object_id for o in static.objects if o.name == "table"])
    motors = classes == ObjectClass.ROBOT_MOTOR
    regions = {"skin": skin, "cloth": cloth, "table": table, "motors": motors}
    for name, mask in regions.items():
        assert np.count_nonzero(mask) > 50, name
    median = {name: float(np.median(temperature[mask])) for name, mask in regions.items()}
    assert median["motors"] > median["skin"] > median["cloth"] > median["table"]
    assert 33.0 <= median["skin"] <= 37.0 and 28.0 <= median["cloth"] <= 32.0
    # The noise is about 0.05 C.
    assert np.std(temperature[table]) == pytest.approx(0.05, rel=0.2)


def test_thermal_background_is_room_temperature() -> None:
    camera = small_camera("thermal", noise=ThermalNoise(sigma_c=0.05, ambient_c=22.0))
    _, ids = DepthRenderer(camera, ShapeSet()).render(spheres_only([(2, 0, 0)], [0.2]))
    lut = np.full(4096, 99.0, dtype=np.float32)
    lut[1000] = 36.0
    temperature = ThermalSensor(camera, np.random.default_rng(0)).measure(ids, lut)
    assert np.median(temperature[ids == 0]) == pytest.approx(22.0, abs=0.01)
    assert np.median(temperature[ids == 1000]) == pytest.approx(36.0, abs=0.01)


# ---------------------------------------------------------------------------------------------
# What the default rig sees
# ---------------------------------------------------------------------------------------------


def test_overhead_camera_sees_all_six_boxes(static, renderers) -> None:
    ids = renderers["realsense"].static_ids
    for region in range(6):
        box = [o.object_id for o in static.objects if o.name == f"parts_box_{region}"]
        bottom, walls = box[0], box[1:]
        assert np.count_nonzero(ids == bottom) > 300, region  # seen into the open top
        assert all(np.count_nonzero(ids == wall) > 0 for wall in walls), region


def test_kinect_sees_the_worker_station_and_both_decoys(static, renderers) -> None:
    dynamic, _ = reaching_scene()
    labels = dynamic.labels(static.labels)
    for camera_id in ("kinect", "thermal"):
        _, ids = renderers[camera_id].render(dynamic.shapes())
        classes = labels.classes_of(ids)
        head = WORKER_ID_BASE  # the first capsule of worker 0
        assert np.count_nonzero(ids == head) > 200, camera_id
        assert np.count_nonzero(classes == ObjectClass.WORKER) > 3000, camera_id
        assert np.count_nonzero(classes == ObjectClass.MANNEQUIN) > 2000, camera_id
        assert np.count_nonzero(classes == ObjectClass.COAT_RACK) > 300, camera_id
        assert np.count_nonzero(classes == ObjectClass.ROBOT_MOTOR) > 50, camera_id


# ---------------------------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------------------------


def test_region_of_point() -> None:
    layout = default_layout()
    for region, (x, y) in enumerate(layout.box_centres_xy):
        assert region_of_point((x, y, 0.04)) == region
        assert region_of_point((x + 0.07, y - 0.09, 0.30)) == region  # a hand above the rim
        assert region_of_point((x, y, 0.40)) == -1  # above the region
    assert region_of_point((0.45, -0.15, 0.05)) == -1  # between two boxes
    assert region_of_point((*layout.worker_station_xy, 0.5)) == -1
    points = [(0.70, 0.30, 0.1), (0.0, 0.0, 0.0)]
    np.testing.assert_array_equal(layout.regions_of_points(points), [5, -1])


def test_the_truth_is_to_the_person_with_their_tool_and_the_robot_as_rendered() -> None:
    from common.geometry import capsules_to_spheres_min_distance
    from common.robot_model import sia5d
    from services.workcell_sim.motion import ProceduralEpisodes
    from services.workcell_sim.world import Workcell, robot_body, worker_body
    from tools.simcell import robot_geometry

    robot = robot_geometry(sia5d(), np.zeros(7))
    episodes = ProceduralEpisodes(4)
    cell = Workcell(episodes, seed=4)
    spheres = robot_body(robot).spheres  # link spheres and motors
    held = 0
    for t in np.arange(6.0, 30.0, 0.5):
        truth = cell.step(float(t), robot).truth
        pose = episodes.pose_at(float(t))
        body, _ = worker_body(pose, episodes.dims, cell.layout.floor_z)
        expected = float(capsules_to_spheres_min_distance(body, spheres).distance)
        tool, in_hand = cell.tool_at(float(t), pose)
        if in_hand:
            held += 1
            to_tool = capsules_to_spheres_min_distance(tool, spheres).distance
            expected = min(expected, float(to_tool))
        assert truth.min_distance_m == pytest.approx(expected)
        assert cell.true_distance(float(t), robot) == pytest.approx(expected)
    assert held > 5
