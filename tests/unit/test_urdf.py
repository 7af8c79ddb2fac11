"""URDF loading, mesh readers, sphere fitting and the committed SIA5D sphere file."""

from __future__ import annotations

import hashlib
import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from common.robot_model import rpy_to_matrix, sia5d, transform_from_xyz_rpy
from common.urdf import (
    Mesh,
    UrdfError,
    bounding_spheres,
    load_urdf,
    load_urdf_with_sources,
    main,
    read_collada,
    read_stl,
    resolve_mesh_path,
)

REPO = Path(__file__).resolve().parents[2]
SIA5D_DIR = REPO.parent / "shared" / "data" / "robots" / "motoman_sia5d"
RNG_SEED = 7
# The sphere file rounds to micrometres and grows radii by 1 um to stay conservative.
COVER_TOL = 1e-9


def surface_samples(mesh: Mesh, per_triangle: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform random points on every triangle of ``mesh``."""
    a, b = rng.random((2, len(mesh.triangles), per_triangle, 1))
    flip = a + b > 1.0
    a, b = np.where(flip, 1.0 - a, a), np.where(flip, 1.0 - b, b)
    p0, p1, p2 = (mesh.vertices[mesh.triangles[:, i]][:, None, :] for i in range(3))
    return (p0 + a * (p1 - p0) + b * (p2 - p0)).reshape(-1, 3)


def uncovered(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Points outside every sphere."""
    distance = np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=2)
    return points[~np.any(distance <= radii + COVER_TOL, axis=1)]


def box_mesh(size: tuple[float, float, float]) -> Mesh:
    """A closed box centred at the origin, 8 vertices and 12 triangles."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) / 2.0
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    triangles = [(f[0], f[1], f[2]) for f in faces] + [(f[0], f[2], f[3]) for f in faces]
    return Mesh(corners * np.array(size), np.array(triangles))


# ================================================================================ sphere fit
def test_spheres_cover_random_points_exactly():
    rng = np.random.default_rng(RNG_SEED)
    points = rng.normal(size=(500, 3)) * [0.3, 0.05, 0.08] + [1.0, -2.0, 0.5]
    centres, radii = bounding_spheres(points, 4)
    assert 1 <= len(radii) <= 4
    assert len(uncovered(points, centres, radii)) == 0
    # Exact cover: some point touches each sphere, so no radius is larger than needed.
    distance = np.linalg.norm(points[:, None, :] - centres[None], axis=2)
    in_sphere = distance <= radii + 1e-12
    assert np.allclose([distance[in_sphere[:, j], j].max() for j in range(len(radii))], radii)


def test_long_box_gets_several_spheres_covering_its_whole_surface():
    box = box_mesh((1.0, 0.1, 0.1))
    centres, radii = bounding_spheres(box.vertices, 5, edges=box.edges())
    assert len(radii) >= 3  # one sphere would have radius > 0.5
    samples = surface_samples(box, 200, np.random.default_rng(RNG_SEED))
    assert len(uncovered(samples, centres, radii)) == 0


def test_without_edges_only_vertices_are_promised():
    box = box_mesh((1.0, 0.1, 0.1))
    centres, radii = bounding_spheres(box.vertices, 5, min_spheres=5)
    assert len(uncovered(box.vertices, centres, radii)) == 0
    # The middle of the box has no vertices: vertex-only fitting leaves it out.
    assert len(uncovered(np.zeros((1, 3)), centres, radii)) == 1


def test_sphere_fit_argument_checks():
    with pytest.raises(ValueError):
        bounding_spheres(np.zeros((3, 3)), 2, min_spheres=3)
    centres, radii = bounding_spheres(np.zeros((0, 3)), 3)
    assert centres.shape == (0, 3) and radii.shape == (0,)


# ================================================================================ mesh files
COLLADA_TEMPLATE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit meter="0.001" name="millimetre"/><up_axis>Y_UP</up_axis></asset>
  <library_geometries>
    <geometry id="g">
      <mesh>
        <source id="g-pos">
          <float_array id="g-pos-array" count="12">0 0 0 10 0 0 0 20 0 0 0 30</float_array>
          <technique_common>
            <accessor source="#g-pos-array" count="4" stride="3"/>
          </technique_common>
        </source>
        <vertices id="g-vtx"><input semantic="POSITION" source="#g-pos"/></vertices>
        <polylist count="2">
          <input semantic="VERTEX" source="#g-vtx" offset="0"/>
          <input semantic="NORMAL" source="#g-vtx" offset="1"/>
          <vcount>3 3</vcount>
          <p>0 0 1 1 2 2 0 0 2 2 3 3</p>
        </polylist>
      </mesh>
    </geometry>
  </library_geometries>
  <library_visual_scenes>
    <visual_scene id="scene">
      <node id="outer">
        <translate>100 0 0</translate>
        <node id="inner">
          <rotate>0 0 1 90</rotate>
          <scale>2 2 2</scale>
          <instance_geometry url="#g"/>
        </node>
      </node>
      <node id="second">
        <matrix>1 0 0 0  0 1 0 5  0 0 1 0  0 0 0 1</matrix>
        <instance_geometry url="#g"/>
      </node>
    </visual_scene>
  </library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>
"""


def test_collada_applies_node_transforms_and_units(tmp_path):
    path = tmp_path / "part.dae"
    path.write_text(COLLADA_TEMPLATE)
    mesh = read_collada(path)
    raw = np.array([[0, 0, 0], [10, 0, 0], [0, 20, 0], [0, 0, 30]], dtype=float)
    # outer/inner: translate(100,0,0) . rotz(90) . scale(2); second: translate(0,5,0); in mm.
    rotated = raw * 2.0 @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]).T + [100, 0, 0]
    expected = np.concatenate([rotated, raw + np.array([0, 5, 0])]) * 0.001
    np.testing.assert_allclose(mesh.vertices, expected, atol=1e-12)
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])


def write_binary_stl(path: Path, triangles: np.ndarray, header: bytes = b"binary") -> None:
    records = b"".join(
        struct.pack("<3f9fH", 0.0, 0.0, 0.0, *triangle.ravel(), 0) for triangle in triangles
    )
    path.write_bytes(header.ljust(80, b" ") + struct.pack("<I", len(triangles)) + records)


def test_stl_binary_even_with_solid_header_and_ascii(tmp_path):
    triangles = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 1], [1, 0, 1], [0, 1, 1]]])
    binary = tmp_path / "b.stl"
    write_binary_stl(binary, triangles, header=b"solid but actually binary")
    mesh = read_stl(binary)
    np.testing.assert_allclose(mesh.vertices, triangles.reshape(-1, 3))
    assert mesh.triangles.shape == (2, 3)
    ascii_path = tmp_path / "a.stl"
    facets = "".join(
        "facet normal 0 0 1\n outer loop\n"
        + "".join(f"  vertex {x} {y} {z}\n" for x, y, z in triangle)
        + " endloop\nendfacet\n"
        for triangle in triangles
    )
    ascii_path.write_text(f"solid test\n{facets}endsolid test\n")
    np.testing.assert_allclose(read_stl(ascii_path).vertices, triangles.reshape(-1, 3))


def test_package_paths_resolve_by_stripping_then_by_name(tmp_path):
    collision = tmp_path / "meshes" / "collision"
    visual = tmp_path / "meshes" / "visual"
    collision.mkdir(parents=True)
    visual.mkdir(parents=True)
    for folder in (collision, visual):
        (folder / "link.dae").write_text("x")
    (tmp_path / "meshes" / "direct.stl").write_text("x")
    kwargs = {"urdf_dir": tmp_path, "mesh_root": tmp_path}
    assert resolve_mesh_path("package://pkg/meshes/direct.stl", **kwargs) == (
        tmp_path / "meshes" / "direct.stl"
    )
    found = resolve_mesh_path("package://pkg/meshes/robot/collision/link.dae", **kwargs)
    assert found == collision / "link.dae"
    mapped = resolve_mesh_path(
        "package://pkg/link.dae", urdf_dir=tmp_path, mesh_root=tmp_path / "none",
        package_dirs={"pkg": visual},
    )  # fmt: skip
    assert mapped == visual / "link.dae"
    with pytest.raises(UrdfError, match="ambiguous"):
        resolve_mesh_path("package://pkg/other/link.dae", **kwargs)
    with pytest.raises(UrdfError, match="not found"):
        resolve_mesh_path("package://pkg/meshes/missing.dae", **kwargs)


# ============================================================================ synthetic URDF
SYNTHETIC_URDF = """<?xml version="1.0"?>
<robot name="toy">
  <link name="base">
    <collision><geometry><box size="0.2 0.2 0.1"/></geometry></collision>
  </link>
  <link name="mount"/>
  <link name="arm">
    <collision>
      <origin xyz="0.2 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.03" length="0.4"/></geometry>
    </collision>
  </link>
  <link name="arm_cap">
    <collision><geometry><mesh filename="package://toy_pkg/meshes/cap.stl" scale="2 2 2"/>
    </geometry></collision>
  </link>
  <link name="camera">
    <collision><origin xyz="0 0.05 0"/><geometry><sphere radius="0.02"/></geometry></collision>
  </link>
  <link name="forearm">
    <collision><geometry><box size="0.3 0.04 0.04"/></geometry></collision>
  </link>
  <link name="flange"/>
  <joint name="base_to_mount" type="fixed">
    <parent link="base"/><child link="mount"/><origin xyz="0 0 0.1" rpy="0 0 0.3"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="mount"/><child link="arm"/><origin xyz="0 0 0.05"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="1.5" effort="10"/>
  </joint>
  <joint name="cap_mount" type="fixed">
    <parent link="arm"/><child link="arm_cap"/><origin xyz="0.4 0 0" rpy="0.2 0 0"/>
  </joint>
  <joint name="camera_mount" type="fixed">
    <parent link="arm"/><child link="camera"/><origin xyz="0.1 0 0"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="arm_cap"/><child link="forearm"/><origin xyz="0 0 0.02" rpy="0 0 -0.5"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="to_flange" type="fixed">
    <parent link="forearm"/><child link="flange"/><origin xyz="0.3 0 0" rpy="0 0.4 0"/>
  </joint>
</robot>
"""

CAP_TRIANGLES = np.array([[[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0.01]]])


@pytest.fixture
def toy_urdf(tmp_path) -> Path:
    (tmp_path / "meshes").mkdir()
    write_binary_stl(tmp_path / "meshes" / "cap.stl", CAP_TRIANGLES)
    path = tmp_path / "urdf" / "toy.urdf"
    path.parent.mkdir()
    path.write_text(SYNTHETIC_URDF)
    (tmp_path / "package.xml").write_text("<package><name>toy_pkg</name></package>")
    return path


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    rotation = np.eye(4)
    rotation[:3, :3] = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
    return rotation


def test_fixed_joints_fold_into_origins_and_tool(toy_urdf):
    model = load_urdf(toy_urdf)  # mesh root found through package.xml
    assert model.link_names == ("base", "arm", "forearm")
    assert model.joint_names == ("shoulder", "elbow")
    assert model.tool_name == "flange"
    assert math.isinf(model.joints[1].lower) and math.isinf(model.joints[1].velocity_limit)
    assert model.joints[0].velocity_limit == 1.5
    q = np.array([0.7, -1.9])
    t = transform_from_xyz_rpy
    arm = t([0, 0, 0.1], [0, 0, 0.3]) @ t([0, 0, 0.05], [0, 0, 0]) @ rot_axis([0, 1, 0], q[0])
    forearm = arm @ t([0.4, 0, 0], [0.2, 0, 0]) @ t([0, 0, 0.02], [0, 0, -0.5])
    forearm = forearm @ rot_axis([0, 0, 1], q[1])
    frames = model.link_transforms(q)
    np.testing.assert_allclose(frames[1], arm, atol=1e-12)
    np.testing.assert_allclose(frames[2], forearm, atol=1e-12)
    np.testing.assert_allclose(model.tcp_pose(q), forearm @ t([0.3, 0, 0], [0, 0.4, 0]))


def test_geometry_of_fixed_children_joins_the_moving_link(toy_urdf):
    model = load_urdf(toy_urdf, max_spheres=3)
    arm = model.link_geometry[1]
    # The camera's primitive sphere is kept exactly, at its pose in the arm frame.
    assert np.any(np.all(np.isclose(arm.centres, [0.1, 0.05, 0.0]), axis=1))
    assert 0.02 in arm.radii.tolist()
    cap = (CAP_TRIANGLES.reshape(-1, 3) * 2.0) @ rpy_to_matrix([0.2, 0, 0]).T + [0.4, 0, 0]
    # The cylinder lies along the arm's x axis, from 0 to 0.4 m, radius 0.03: sample its solid.
    rng = np.random.default_rng(RNG_SEED)
    angle, radius = rng.uniform(0, 2 * math.pi, 2000), 0.03 * np.sqrt(rng.random(2000))
    radius[:1000] = 0.03  # half of them on the curved surface
    solid = np.column_stack(
        [rng.uniform(0, 0.4, 2000), radius * np.cos(angle), radius * np.sin(angle)]
    )
    assert len(uncovered(np.concatenate([cap, solid]), arm.centres, arm.radii)) == 0
    box = box_mesh((0.2, 0.2, 0.1))
    base = model.link_geometry[0]
    box_points = np.concatenate([box.vertices, surface_samples(box, 100, rng)])
    assert len(uncovered(box_points, base.centres, base.radii)) == 0


def test_tip_link_selects_a_shorter_chain(toy_urdf):
    model = load_urdf(toy_urdf, tip_link="arm_cap")
    assert model.joint_names == ("shoulder",)
    assert model.tool_name == "arm_cap"


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('name="elbow" type="continuous"', 'name="elbow" type="prismatic"', "prismatic"),
        ('<limit lower="-2" upper="2" velocity="1.5" effort="10"/>', "", "no <limit>"),
        ("cap.stl", "nothere.stl", "not found"),
        ("<sphere radius", "<capsule radius", "capsule"),
    ],
)
def test_unsupported_urdf_content_raises(toy_urdf, old, new, message):
    toy_urdf.write_text(SYNTHETIC_URDF.replace(old, new))
    with pytest.raises(UrdfError, match=message):
        load_urdf(toy_urdf)


def test_cli_writes_a_sphere_file(toy_urdf, tmp_path):
    out = tmp_path / "out" / "spheres.json"
    assert main(["--urdf", str(toy_urdf), "--out", str(out), "--max-spheres", "2"]) == 0
    data = json.loads(out.read_text())
    assert set(data["links"]) == {"base", "arm", "forearm"}
    assert "bounding-sphere fitting" in data["provenance"]
    assert data["regenerate"].startswith("python -m common.urdf --urdf")
    assert data["links"]["arm"]["sources"][0]["mesh"] == "meshes/cap.stl"
    with pytest.raises(SystemExit) as help_exit:
        main(["--help"])
    assert help_exit.value.code == 0


# =========================================================================== real SIA5D data
@pytest.fixture(scope="module")
def sia5d_loaded():
    if not (SIA5D_DIR / "urdf" / "sia5d.urdf").is_file():
        pytest.skip(f"{SIA5D_DIR} is absent (the shared data folder ships beside the repo)")
    return load_urdf_with_sources(SIA5D_DIR / "urdf" / "sia5d.urdf", SIA5D_DIR)


def link_meshes(loaded) -> dict[str, Mesh]:
    # All SIA5D collision origins are identity, so mesh coordinates are link coordinates.
    return {
        name: Mesh.merge([read_collada(path) for path in paths])
        for name, paths in loaded.mesh_sources.items()
    }


def test_sia5d_urdf_kinematics_match_the_factory(sia5d_loaded):
    loaded, factory = sia5d_loaded.model, sia5d()
    assert loaded.link_names == factory.link_names
    assert loaded.joint_names == factory.joint_names
    assert loaded.tool_name == factory.tool_name
    np.testing.assert_allclose(loaded.lower_limits, factory.lower_limits)
    np.testing.assert_allclose(loaded.upper_limits, factory.upper_limits)
    np.testing.assert_allclose(loaded.velocity_limits, factory.velocity_limits)
    q = np.random.default_rng(RNG_SEED).uniform(factory.lower_limits, factory.upper_limits, (50, 7))
    np.testing.assert_allclose(loaded.link_transforms(q), factory.link_transforms(q), atol=1e-12)
    np.testing.assert_allclose(loaded.tcp_pose(q), factory.tcp_pose(q), atol=1e-12)


def test_sia5d_meshes_resolve_to_collision_files(sia5d_loaded):
    for name, paths in sia5d_loaded.mesh_sources.items():
        assert len(paths) == 1
        assert paths[0].parent.name == "collision"
        assert paths[0].stem == ("base" if name == "base_link" else name)


@pytest.mark.parametrize("source", ["fitted", "committed"])
def test_sia5d_spheres_cover_every_vertex_and_triangle(sia5d_loaded, source):
    model = sia5d_loaded.model if source == "fitted" else sia5d()
    rng = np.random.default_rng(RNG_SEED)
    for geometry, (name, mesh) in zip(
        model.link_geometry, link_meshes(sia5d_loaded).items(), strict=True
    ):
        assert len(uncovered(mesh.vertices, geometry.centres, geometry.radii)) == 0, name
        samples = surface_samples(mesh, 3, rng)
        assert len(uncovered(samples, geometry.centres, geometry.radii)) == 0, name


def test_committed_sphere_file_is_current(sia5d_loaded):
    data = json.loads((REPO / "common" / "robots" / "sia5d_spheres.json").read_text())
    assert "ROS-Industrial" in data["provenance"] and "bounding-sphere" in data["provenance"]
    assert data["regenerate"].startswith("python -m common.urdf")
    for name, paths in sia5d_loaded.mesh_sources.items():
        recorded = data["links"][name]["sources"]
        actual = [{"mesh": p.relative_to(SIA5D_DIR).as_posix()} for p in paths]
        assert [{"mesh": r["mesh"]} for r in recorded] == actual
        assert [r["sha256"] for r in recorded] == [
            hashlib.sha256(p.read_bytes()).hexdigest() for p in paths
        ], f"{name}: mesh changed since the sphere file was generated; regenerate it"
