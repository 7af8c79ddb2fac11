"""URDF loader producing a :class:`common.robot_model.RobotModel`, with collision-sphere fitting.

Reads a URDF with ``xml.etree``, extracts the serial chain from the root link to a tip link,
loads the collision meshes (COLLADA or STL) and covers every link with a few spheres fitted along
the principal axis of its collision geometry.  Run as a module to (re)generate a sphere file::

    python -m common.urdf --urdf ROBOT.urdf --mesh-root PACKAGE_DIR --out spheres.json

Sphere fitting is conservative: every mesh vertex, and every point of every mesh triangle, lies
inside at least one sphere (see :func:`bounding_spheres`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import re
import shlex
import struct
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from common.robot_model import (
    SPHERE_FILE_FORMAT,
    Joint,
    LinkGeometry,
    RobotModel,
    matrix_to_rpy,
    rotation_about_axis,
    transform_from_xyz_rpy,
)

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

_MOVABLE_JOINTS = ("revolute", "continuous")
# Sides of the circumscribed polygon standing in for a round cylinder.
_CYLINDER_SIDES = 16
# Samples for the union-volume estimate that picks the sphere count per link.
_VOLUME_SAMPLES = 20_000
# COLLADA <instance_node> chains deeper than this are treated as cyclic.
_MAX_NODE_DEPTH = 32


class UrdfError(ValueError):
    """The URDF, or a mesh it references, cannot be turned into a robot model."""


# ==================================================================================== meshes
@dataclass(frozen=True, eq=False)
class Mesh:
    """Vertices (V, 3) in metres and triangles (T, 3) indexing them (T may be 0)."""

    vertices: FloatArray
    triangles: IntArray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.intp))

    def edges(self) -> IntArray:
        """Unique undirected triangle edges (E, 2)."""
        if len(self.triangles) == 0:
            return np.zeros((0, 2), dtype=np.intp)
        pairs = np.concatenate(
            [self.triangles[:, [0, 1]], self.triangles[:, [1, 2]], self.triangles[:, [2, 0]]]
        )
        return np.unique(np.sort(pairs, axis=1), axis=0)

    def transformed(self, transform: ArrayLike) -> Mesh:
        t = np.asarray(transform, dtype=np.float64)
        return Mesh(self.vertices @ t[:3, :3].T + t[:3, 3], self.triangles)

    @staticmethod
    def merge(meshes: Sequence[Mesh]) -> Mesh:
        if not meshes:
            return Mesh(np.zeros((0, 3)))
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate(
                [m.triangles + off for m, off in zip(meshes, offsets, strict=True)]
            ).astype(np.intp),
        )


def _strip_namespaces(root: ET.Element) -> ET.Element:
    # COLLADA files carry a default namespace; plain tag names keep the queries readable.
    for element in root.iter():
        element.tag = element.tag.rsplit("}", 1)[-1]
    return root


def _floats(text: str | None) -> FloatArray:
    return np.array((text or "").split(), dtype=np.float64)


def _collada_transform(node: ET.Element) -> FloatArray:
    """Local transform of a COLLADA <node>: its transform children composed in document order."""
    transform = np.eye(4)
    for child in node:
        values = _floats(child.text)
        step = np.eye(4)
        if child.tag == "matrix":
            step = values.reshape(4, 4)  # COLLADA writes matrices row-major
        elif child.tag == "translate":
            step[:3, 3] = values
        elif child.tag == "scale":
            step[:3, :3] = np.diag(values)
        elif child.tag == "rotate":
            step[:3, :3] = rotation_about_axis(values[:3], math.radians(values[3]))
        elif child.tag in ("lookat", "skew"):
            raise UrdfError(f"COLLADA <{child.tag}> node transforms are not supported")
        else:
            continue
        transform = transform @ step
    return transform


def _collada_polygons(primitive: ET.Element) -> list[NDArray[np.intp]]:
    """Position indices of the polygons of a <triangles>, <polylist> or <polygons> element.

    Each <p> of <triangles> comes back as one (T, 3) block, other polygons one by one.
    """
    inputs = primitive.findall("input")
    stride = 1 + max((int(i.get("offset", "0")) for i in inputs), default=0)
    vertex_inputs = [i for i in inputs if i.get("semantic") == "VERTEX"]
    if not vertex_inputs:
        return []
    offset = int(vertex_inputs[0].get("offset", "0"))

    def positions(p: ET.Element) -> NDArray[np.intp]:
        return np.array((p.text or "").split(), dtype=np.intp)[offset::stride]

    if primitive.tag == "triangles":
        return [positions(p).reshape(-1, 3) for p in primitive.findall("p")]
    if primitive.tag == "polylist":
        counts = np.array((primitive.findtext("vcount") or "").split(), dtype=np.intp)
        indices = positions(primitive.find("p")) if primitive.find("p") is not None else []
        return list(np.split(indices, np.cumsum(counts)[:-1])) if len(counts) else []
    return [positions(p) for p in primitive.findall("p")]  # <polygons>: one <p> per polygon


def _fan_triangles(polygons: list[NDArray[np.intp]]) -> IntArray:
    triangles = []
    for polygon in polygons:
        if polygon.ndim == 2:
            triangles.append(polygon)
        elif len(polygon) >= 3:
            fan = np.stack([np.full(len(polygon) - 2, polygon[0]), polygon[1:-1], polygon[2:]], 1)
            triangles.append(fan)
    if not triangles:
        return np.zeros((0, 3), dtype=np.intp)
    return np.concatenate(triangles).astype(np.intp)


def _collada_geometry(geometry: ET.Element) -> Mesh | None:
    mesh = geometry.find("mesh")
    if mesh is None:
        return None
    position_input = mesh.find("vertices/input[@semantic='POSITION']")
    if position_input is None:
        raise UrdfError(f"COLLADA geometry {geometry.get('id')!r} has no POSITION input")
    source_id = position_input.get("source", "").lstrip("#")
    source = next((s for s in mesh.findall("source") if s.get("id") == source_id), None)
    if source is None or source.find("float_array") is None:
        raise UrdfError(f"COLLADA position source {source_id!r} not found")
    accessor = source.find("technique_common/accessor")
    stride = int(accessor.get("stride", "3")) if accessor is not None else 3
    values = _floats(source.findtext("float_array"))
    vertices = values.reshape(-1, stride)[:, :3]
    polygons = [
        polygon
        for tag in ("triangles", "polylist", "polygons")
        for primitive in mesh.findall(tag)
        for polygon in _collada_polygons(primitive)
    ]
    triangles = _fan_triangles(polygons)
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(vertices)):
        raise UrdfError(f"COLLADA geometry {geometry.get('id')!r} indexes missing vertices")
    return Mesh(vertices, triangles)


def _collada_scene_meshes(root: ET.Element, geometries: Mapping[str, Mesh]) -> list[Mesh] | None:
    """Meshes instanced by the document's visual scene with node transforms applied."""
    scene_url = root.find("scene/instance_visual_scene")
    scenes = root.findall("library_visual_scenes/visual_scene")
    if scene_url is not None:
        scenes = [s for s in scenes if s.get("id") == scene_url.get("url", "").lstrip("#")]
    if not scenes:
        return None
    library_nodes = {n.get("id"): n for n in root.findall("library_nodes/node")}
    meshes: list[Mesh] = []

    def visit(node: ET.Element, parent: FloatArray, depth: int) -> None:
        if depth > _MAX_NODE_DEPTH:
            raise UrdfError("COLLADA node hierarchy too deep (cyclic <instance_node>?)")
        transform = parent @ _collada_transform(node)
        for instance in node.findall("instance_geometry"):
            mesh = geometries.get(instance.get("url", "").lstrip("#"))
            if mesh is not None:
                meshes.append(mesh.transformed(transform))
        for instance in node.findall("instance_node"):
            target = library_nodes.get(instance.get("url", "").lstrip("#"))
            if target is not None:
                visit(target, transform, depth + 1)
        for child in node.findall("node"):
            visit(child, transform, depth + 1)

    for top in scenes[0].findall("node"):
        visit(top, np.eye(4), 0)
    return meshes or None


def read_collada(path: str | Path) -> Mesh:
    """Vertex positions and triangles of a COLLADA file, in metres.

    The ``<up_axis>`` tag is deliberately ignored, like ROS' own mesh loaders do: exporters such
    as MeshLab always write ``Y_UP`` while the coordinates are already in the link frame.
    """
    try:
        root = _strip_namespaces(ET.parse(path).getroot())
    except ET.ParseError as exc:
        raise UrdfError(f"{path}: not valid XML: {exc}") from exc
    try:
        return _collada_mesh(root, path)
    except UrdfError:
        raise
    except (ValueError, IndexError) as exc:  # numbers that do not parse or do not fit
        raise UrdfError(f"{path}: malformed COLLADA: {exc}") from exc


def _collada_mesh(root: ET.Element, path: str | Path) -> Mesh:
    geometries = {}
    for geometry in root.findall("library_geometries/geometry"):
        mesh = _collada_geometry(geometry)
        if mesh is not None:
            geometries[geometry.get("id", "")] = mesh
    if not geometries:
        raise UrdfError(f"{path}: no mesh geometry")
    meshes = _collada_scene_meshes(root, geometries) or list(geometries.values())
    unit = root.find("asset/unit")
    metres_per_unit = float(unit.get("meter", "1")) if unit is not None else 1.0
    merged = Mesh.merge(meshes)
    return Mesh(merged.vertices * metres_per_unit, merged.triangles)


def read_stl(path: str | Path) -> Mesh:
    """Triangles of a binary or ASCII STL file (one vertex per triangle corner)."""
    data = Path(path).read_bytes()
    count = struct.unpack_from("<I", data, 80)[0] if len(data) >= 84 else -1
    if len(data) == 84 + 50 * count:
        # Some binary files also begin with "solid", so the size check must come first.
        record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
        corners = np.frombuffer(data, dtype=record, count=count, offset=84)["corners"]
        vertices = corners.reshape(-1, 3).astype(np.float64)
    else:
        text = data.decode("ascii", errors="replace").split()
        if not text or text[0] != "solid":
            raise UrdfError(f"{path}: neither binary nor ASCII STL")
        rows = [text[i + 1 : i + 4] for i, word in enumerate(text) if word == "vertex"]
        vertices = np.array(rows, dtype=np.float64).reshape(-1, 3)
        if len(vertices) % 3:
            raise UrdfError(f"{path}: ASCII STL with incomplete facets")
    return Mesh(vertices, np.arange(len(vertices), dtype=np.intp).reshape(-1, 3))


def load_mesh(path: str | Path, scale: ArrayLike = (1.0, 1.0, 1.0)) -> Mesh:
    """A COLLADA or STL mesh scaled per axis."""
    suffix = Path(path).suffix.lower()
    if suffix == ".dae":
        mesh = read_collada(path)
    elif suffix == ".stl":
        mesh = read_stl(path)
    else:
        raise UrdfError(f"{path}: unsupported mesh format {suffix!r} (use .dae or .stl)")
    return Mesh(mesh.vertices * np.asarray(scale, dtype=np.float64), mesh.triangles)


# ============================================================================ sphere fitting
def _slab_points(
    vertices: FloatArray, edges: IntArray, s: FloatArray, bounds: FloatArray
) -> list[FloatArray]:
    """Points whose convex hull contains the part of the mesh inside each slab.

    A triangle cut by two parallel planes becomes a polygon whose corners are its own vertices
    inside the slab plus the points where its edges cross the planes; those crossings are added
    to both neighbouring slabs.
    """
    crossings: list[FloatArray] = []
    for plane in bounds[1:-1]:
        a, b = edges[:, 0], edges[:, 1]
        crosses = (np.minimum(s[a], s[b]) < plane) & (np.maximum(s[a], s[b]) > plane)
        a, b = a[crosses], b[crosses]
        fraction = ((plane - s[a]) / (s[b] - s[a]))[:, None]
        crossings.append(vertices[a] + fraction * (vertices[b] - vertices[a]))
    slabs = []
    for k in range(len(bounds) - 1):
        inside = (s >= bounds[k]) & (s <= bounds[k + 1])
        parts = [vertices[inside]]
        if k > 0:
            parts.append(crossings[k - 1])
        if k < len(bounds) - 2:
            parts.append(crossings[k])
        slabs.append(np.concatenate(parts))
    return slabs


def _axis_sphere(
    points: FloatArray, origin: FloatArray, axis: FloatArray
) -> tuple[FloatArray, float]:
    """Smallest sphere centred on the line origin + t * axis that contains ``points``."""
    rel = points - origin
    along = rel @ axis
    across_sq = np.maximum(np.einsum("ij,ij->i", rel, rel) - along**2, 0.0)

    def radius_sq(t: float) -> float:
        return float(np.max((along - t) ** 2 + across_sq))

    lo, hi = float(along.min()), float(along.max())
    t = lo if hi - lo < 1e-12 else minimize_scalar(radius_sq, bounds=(lo, hi), method="bounded").x
    centre = origin + t * axis
    # The radius is recomputed exactly, so coverage never depends on the optimiser's accuracy.
    radius = float(np.sqrt(np.max(np.einsum("ij,ij->i", points - centre, points - centre))))
    return centre, radius


def _union_volume(centres: FloatArray, radii: FloatArray) -> float:
    """Volume of a union of spheres, estimated from fixed pseudo-random samples.

    A fixed seed keeps the fit deterministic, so a regenerated sphere file is identical.
    """
    low = (centres - radii[:, None]).min(axis=0)
    high = (centres + radii[:, None]).max(axis=0)
    box_volume = float(np.prod(high - low))
    if box_volume <= 0.0:
        return 0.0
    samples = np.random.default_rng(0).uniform(low, high, size=(_VOLUME_SAMPLES, 3))
    inside = np.zeros(len(samples), dtype=bool)
    for centre, radius in zip(centres, radii, strict=True):
        inside |= np.einsum("ij,ij->i", samples - centre, samples - centre) <= radius**2
    return box_volume * float(np.mean(inside))


def _fit_slabs(
    vertices: FloatArray, edges: IntArray, n: int, centre: FloatArray, axis: FloatArray
) -> tuple[FloatArray, FloatArray]:
    s = (vertices - centre) @ axis
    bounds = np.linspace(s.min(), s.max(), n + 1)
    fitted = [
        _axis_sphere(points, centre, axis)
        for points in _slab_points(vertices, edges, s, bounds)
        if len(points)
    ]
    return np.array([c for c, _ in fitted]), np.array([r for _, r in fitted])


def bounding_spheres(
    vertices: ArrayLike,
    max_spheres: int = 5,
    *,
    edges: ArrayLike | None = None,
    min_spheres: int = 1,
    tolerance: float = 0.1,
) -> tuple[FloatArray, FloatArray]:
    """Cover a vertex set with at most ``max_spheres`` spheres along its principal axis.

    The points are split into n equal slabs along their first principal component; each slab
    gets the smallest sphere centred on that axis that contains all of its points, so every
    vertex is covered exactly.  Given the mesh ``edges`` (E, 2), the points where edges cross the
    slab planes are included as well, which makes the spheres cover every triangle, not only its
    corners.

    More slabs do not always mean a tighter fit (a thin slab still needs a sphere as wide as its
    cross-section), so n is the smallest value in [min_spheres, max_spheres] whose union volume
    is within ``tolerance`` of the best union volume over that range.  Returns centres (M, 3)
    and radii (M,), M <= n.
    """
    points = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if not 1 <= min_spheres <= max_spheres:
        raise ValueError("need 1 <= min_spheres <= max_spheres")
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    edge_array = np.zeros((0, 2), dtype=np.intp) if edges is None else np.asarray(edges, np.intp)
    centre = points.mean(axis=0)
    axis = np.linalg.svd(points - centre, full_matrices=False)[2][0]
    fits = [
        _fit_slabs(points, edge_array, n, centre, axis) for n in range(min_spheres, max_spheres + 1)
    ]
    volumes = np.array([_union_volume(centres, radii) for centres, radii in fits])
    chosen = int(np.flatnonzero(volumes <= (1.0 + tolerance) * volumes.min())[0])
    return fits[chosen]


# ====================================================================================== URDF
@dataclass(frozen=True)
class _UrdfJoint:
    name: str
    kind: str
    parent: str
    child: str
    origin: FloatArray
    axis: FloatArray
    lower: float
    upper: float
    velocity: float


@dataclass(frozen=True)
class _Collision:
    origin: FloatArray
    geometry: ET.Element


@dataclass(frozen=True)
class _Urdf:
    name: str
    links: dict[str, list[_Collision]]
    joints: dict[str, _UrdfJoint]  # keyed by child link

    def children(self, link: str) -> list[_UrdfJoint]:
        return [j for j in self.joints.values() if j.parent == link]


def _attr_floats(element: ET.Element | None, name: str, default: str) -> FloatArray:
    text = default if element is None else element.get(name, default)
    values = _floats(text)
    if len(values) != len(default.split()):
        raise UrdfError(f"attribute {name}={text!r}: expected {len(default.split())} numbers")
    return values


def _origin(element: ET.Element) -> FloatArray:
    origin = element.find("origin")
    return transform_from_xyz_rpy(
        _attr_floats(origin, "xyz", "0 0 0"), _attr_floats(origin, "rpy", "0 0 0")
    )


def _parse_joint(element: ET.Element) -> _UrdfJoint:
    name = element.get("name", "?")
    kind = element.get("type", "")
    parent, child = element.find("parent"), element.find("child")
    if parent is None or child is None:
        raise UrdfError(f"joint {name!r} lacks <parent> or <child>")
    limit = element.find("limit")
    lower, upper, velocity = -math.inf, math.inf, math.inf
    if kind == "revolute" and limit is None:
        raise UrdfError(f"revolute joint {name!r} has no <limit>")
    if limit is not None:
        velocity = float(limit.get("velocity", "inf"))
        if kind == "revolute":
            lower, upper = float(limit.get("lower", "0")), float(limit.get("upper", "0"))
    return _UrdfJoint(
        name=name,
        kind=kind,
        parent=parent.get("link", ""),
        child=child.get("link", ""),
        origin=_origin(element),
        axis=_attr_floats(element.find("axis"), "xyz", "1 0 0"),
        lower=lower,
        upper=upper,
        velocity=velocity,
    )


def _parse_urdf(path: str | Path) -> _Urdf:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise UrdfError(f"{path}: cannot read URDF: {exc}") from exc
    if root.tag != "robot":
        raise UrdfError(f"{path}: root element is <{root.tag}>, expected <robot>")
    links = {
        link.get("name", ""): [
            _Collision(_origin(c), c.find("geometry"))
            for c in link.findall("collision")
            if c.find("geometry") is not None
        ]
        for link in root.findall("link")
    }
    joints: dict[str, _UrdfJoint] = {}
    for element in root.findall("joint"):
        joint = _parse_joint(element)
        if joint.child in joints:
            raise UrdfError(f"link {joint.child!r} has two parent joints: not a tree")
        if joint.parent not in links or joint.child not in links:
            raise UrdfError(f"joint {joint.name!r} connects undeclared links")
        joints[joint.child] = joint
    return _Urdf(root.get("name", "robot"), links, joints)


def _chain(urdf: _Urdf, tip_link: str | None) -> tuple[str, list[_UrdfJoint]]:
    """Root link and the joints from it to the tip (default: the leaf with most joints)."""
    roots = [name for name in urdf.links if name not in urdf.joints]
    if len(roots) != 1:
        raise UrdfError(f"expected exactly one root link, found {roots}")

    def path_to(link: str) -> list[_UrdfJoint]:
        path = []
        while link in urdf.joints:
            path.append(urdf.joints[link])
            link = path[-1].parent
            if len(path) > len(urdf.joints):
                raise UrdfError("joint graph contains a cycle")
        return path[::-1]

    if tip_link is None:
        leaves = sorted(name for name in urdf.links if not urdf.children(name))
        tip_link = max(
            leaves,
            key=lambda leaf: (
                sum(j.kind in _MOVABLE_JOINTS for j in path_to(leaf)),
                len(path_to(leaf)),
            ),
        )
    elif tip_link not in urdf.links:
        raise UrdfError(f"tip link {tip_link!r} is not in the URDF")
    return roots[0], path_to(tip_link)


# ============================================================================ mesh resolving
def _package_root(urdf_path: Path) -> Path:
    """Nearest ancestor holding a package.xml, else the URDF's folder."""
    for folder in urdf_path.resolve().parents:
        if (folder / "package.xml").is_file():
            return folder
    return urdf_path.resolve().parent


def resolve_mesh_path(
    uri: str,
    *,
    urdf_dir: Path,
    mesh_root: Path,
    package_dirs: Mapping[str, str | Path] | None = None,
) -> Path:
    """File behind a URDF mesh filename (``package://``, ``file://`` or a relative path).

    ``package://PKG/REL`` is tried as ``package_dirs[PKG]/REL``, then ``mesh_root/REL``, then by
    file name anywhere under ``mesh_root/meshes`` (preferring the candidate sharing the longest
    trailing path with REL, e.g. ``collision/link_s.dae`` over ``visual/link_s.dae``).
    """
    if uri.startswith("file://"):
        path = Path(uri[len("file://") :])
        if path.is_file():
            return path
        raise UrdfError(f"mesh {uri!r} not found")
    if not uri.startswith("package://"):
        path = urdf_dir / uri
        if path.is_file():
            return path
        raise UrdfError(f"mesh {uri!r} not found relative to {urdf_dir}")
    package, _, relative = uri[len("package://") :].partition("/")
    candidates = []
    if package_dirs and package in package_dirs:
        candidates.append(Path(package_dirs[package]) / relative)
    candidates.append(mesh_root / relative)
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return _find_by_name(uri, Path(relative), mesh_root)


def _find_by_name(uri: str, relative: Path, mesh_root: Path) -> Path:
    search_root = mesh_root / "meshes" if (mesh_root / "meshes").is_dir() else mesh_root
    found = sorted(p for p in search_root.rglob(relative.name) if p.is_file())

    def shared_tail(path: Path) -> int:
        count = 0
        for mine, theirs in zip(reversed(path.parts), reversed(relative.parts), strict=False):
            if mine != theirs:
                break
            count += 1
        return count

    if not found:
        raise UrdfError(f"mesh {uri!r} not found under {mesh_root}")
    best = max(shared_tail(p) for p in found)
    matches = [p for p in found if shared_tail(p) == best]
    if len(matches) > 1:
        raise UrdfError(f"mesh {uri!r} is ambiguous under {mesh_root}: {matches}")
    return matches[0]


# ============================================================================== model build
@dataclass
class _LinkParts:
    """Geometry gathered for one model link: meshes in its frame plus primitive spheres."""

    meshes: list[Mesh] = field(default_factory=list)
    spheres: list[tuple[FloatArray, float]] = field(default_factory=list)
    sources: list[Path] = field(default_factory=list)


class _GeometryCollector:
    """Gathers the collision geometry of URDF links into the frames of model links."""

    def __init__(
        self,
        urdf: _Urdf,
        urdf_path: Path,
        mesh_root: Path,
        package_dirs: Mapping[str, str | Path] | None,
        chain_links: set[str],
    ) -> None:
        self._urdf = urdf
        self._urdf_dir = urdf_path.resolve().parent
        self._mesh_root = mesh_root
        self._package_dirs = package_dirs
        self._chain_links = chain_links
        self._cache: dict[Path, Mesh] = {}

    def gather(self, parts: _LinkParts, link: str, in_model_link: FloatArray) -> None:
        """Add ``link``'s geometry, posed at ``in_model_link``, and that of links fixed to it
        off the chain (a camera bracket, say)."""
        for collision in self._urdf.links[link]:
            self._add_geometry(parts, collision.geometry, in_model_link @ collision.origin)
        for joint in self._urdf.children(link):
            if joint.child in self._chain_links:
                continue
            if joint.kind == "fixed":
                self.gather(parts, joint.child, in_model_link @ joint.origin)
            elif self._subtree_has_collision(joint.child):
                logger.warning(
                    "ignoring collision geometry behind %s joint %r: it is not on the chain",
                    joint.kind,
                    joint.name,
                )

    def _subtree_has_collision(self, link: str) -> bool:
        return bool(self._urdf.links[link]) or any(
            self._subtree_has_collision(j.child) for j in self._urdf.children(link)
        )

    def _add_geometry(self, parts: _LinkParts, geometry: ET.Element, pose: FloatArray) -> None:
        shape = next(iter(geometry), None)
        if shape is None:
            raise UrdfError("empty <geometry>")
        if shape.tag == "mesh":
            path = resolve_mesh_path(
                shape.get("filename", ""),
                urdf_dir=self._urdf_dir,
                mesh_root=self._mesh_root,
                package_dirs=self._package_dirs,
            )
            if path not in self._cache:
                self._cache[path] = load_mesh(path)
            scale = _attr_floats(shape, "scale", "1 1 1")
            mesh = Mesh(self._cache[path].vertices * scale, self._cache[path].triangles)
            parts.meshes.append(mesh.transformed(pose))
            parts.sources.append(path)
        elif shape.tag == "box":
            parts.meshes.append(_box_mesh(shape).transformed(pose))
        elif shape.tag == "cylinder":
            parts.meshes.append(_cylinder_mesh(shape).transformed(pose))
        elif shape.tag == "sphere":
            parts.spheres.append((pose[:3, 3].copy(), float(shape.get("radius", "0"))))
        else:
            raise UrdfError(f"unsupported collision geometry <{shape.tag}>")


def _prism_mesh(outline: FloatArray, half_length: float) -> Mesh:
    """Closed triangle mesh of a straight prism over a convex ``outline`` (n, 2) along z.

    Triangles matter: fitted spheres are guaranteed to cover faces only when edges are known.
    """
    n = len(outline)
    ring = np.arange(n)
    following = (ring + 1) % n
    vertices = np.concatenate(
        [np.column_stack([outline, np.full(n, z)]) for z in (-half_length, half_length)]
    )
    sides = np.concatenate(
        [
            np.stack([ring, following, ring + n], 1),
            np.stack([following, following + n, ring + n], 1),
        ]
    )
    fan = np.stack([np.zeros(n - 2, dtype=np.intp), ring[1:-1], ring[2:]], 1)
    return Mesh(vertices, np.concatenate([sides, fan, fan[:, ::-1] + n]).astype(np.intp))


def _box_mesh(shape: ET.Element) -> Mesh:
    hx, hy, hz = _attr_floats(shape, "size", "0 0 0") / 2.0
    return _prism_mesh(np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]), hz)


def _cylinder_mesh(shape: ET.Element) -> Mesh:
    # A circumscribed polygon, so the prism contains the round cylinder.
    rim = float(shape.get("radius", "0")) / math.cos(math.pi / _CYLINDER_SIDES)
    angles = np.linspace(0.0, 2.0 * math.pi, _CYLINDER_SIDES, endpoint=False)
    outline = np.column_stack([rim * np.cos(angles), rim * np.sin(angles)])
    return _prism_mesh(outline, float(shape.get("length", "0")) / 2.0)


def _fit_link(parts: _LinkParts, max_spheres: int, min_spheres: int) -> LinkGeometry:
    centres, radii = np.zeros((0, 3)), np.zeros(0)
    mesh = Mesh.merge(parts.meshes)
    if len(mesh.vertices):
        centres, radii = bounding_spheres(
            mesh.vertices, max_spheres, edges=mesh.edges(), min_spheres=min_spheres
        )
    if parts.spheres:
        centres = np.concatenate([centres, [c for c, _ in parts.spheres]])
        radii = np.concatenate([radii, [r for _, r in parts.spheres]])
    return LinkGeometry(centres, radii)


@dataclass(frozen=True)
class LoadedUrdf:
    """A model and, per model link, the mesh files its spheres were fitted to."""

    model: RobotModel
    mesh_sources: dict[str, list[Path]]
    mesh_root: Path


def load_urdf_with_sources(
    path: str | Path,
    mesh_root: str | Path | None = None,
    *,
    tip_link: str | None = None,
    package_dirs: Mapping[str, str | Path] | None = None,
    max_spheres: int = 5,
    min_spheres: int = 1,
    base_transform: ArrayLike | None = None,
) -> LoadedUrdf:
    """Like :func:`load_urdf`, also reporting which mesh files each link was fitted to."""
    try:
        return _load(
            Path(path), mesh_root, tip_link, package_dirs, max_spheres, min_spheres, base_transform
        )
    except UrdfError:
        raise
    except ValueError as exc:  # e.g. a number that does not parse, or a zero joint axis
        raise UrdfError(f"{path}: {exc}") from exc


def _load(
    urdf_path: Path,
    mesh_root: str | Path | None,
    tip_link: str | None,
    package_dirs: Mapping[str, str | Path] | None,
    max_spheres: int,
    min_spheres: int,
    base_transform: ArrayLike | None,
) -> LoadedUrdf:
    urdf = _parse_urdf(urdf_path)
    root, chain = _chain(urdf, tip_link)
    root_dir = Path(mesh_root) if mesh_root is not None else _package_root(urdf_path)
    chain_links = {root} | {j.child for j in chain}
    collector = _GeometryCollector(urdf, urdf_path, root_dir, package_dirs, chain_links)

    joints: list[Joint] = []
    link_names = [root]
    parts = [_LinkParts()]
    collector.gather(parts[0], root, np.eye(4))
    pending = np.eye(4)  # fixed transforms since the last movable joint
    for joint in chain:
        if joint.kind == "fixed":
            pending = pending @ joint.origin
            collector.gather(parts[-1], joint.child, pending)
            continue
        joints.append(_model_joint(joint, pending))
        link_names.append(joint.child)
        parts.append(_LinkParts())
        collector.gather(parts[-1], joint.child, np.eye(4))
        pending = np.eye(4)
    if not joints:
        raise UrdfError("the chain to the tip link has no revolute or continuous joint")
    model = RobotModel(
        name=urdf.name,
        joints=tuple(joints),
        link_names=tuple(link_names),
        link_geometry=tuple(_fit_link(p, max_spheres, min_spheres) for p in parts),
        tool_transform=pending,
        base_transform=np.eye(4) if base_transform is None else np.asarray(base_transform),
        tool_name=chain[-1].child,
    )
    sources = {name: p.sources for name, p in zip(link_names, parts, strict=True)}
    return LoadedUrdf(model, sources, root_dir)


def _model_joint(joint: _UrdfJoint, preceding_fixed: FloatArray) -> Joint:
    """A model joint whose origin absorbs the fixed joints just before it."""
    if joint.kind not in _MOVABLE_JOINTS:
        raise UrdfError(
            f"joint {joint.name!r} of type {joint.kind!r} is not supported "
            "(only revolute, continuous and fixed)"
        )
    origin = preceding_fixed @ joint.origin
    return Joint(
        name=joint.name,
        origin_xyz=origin[:3, 3],
        origin_rpy=matrix_to_rpy(origin[:3, :3]),
        axis=joint.axis,
        lower=joint.lower,
        upper=joint.upper,
        velocity_limit=joint.velocity,
    )


def load_urdf(
    path: str | Path,
    mesh_root: str | Path | None = None,
    *,
    tip_link: str | None = None,
    package_dirs: Mapping[str, str | Path] | None = None,
    max_spheres: int = 5,
    min_spheres: int = 1,
    base_transform: ArrayLike | None = None,
) -> RobotModel:
    """Robot model of the serial chain from the URDF's root link to ``tip_link``.

    Fixed joints are folded into the next movable joint's origin, or into the tool transform
    after the last one; geometry of fixed-attached links joins the moving link carrying it.
    ``mesh_root`` defaults to the nearest folder above the URDF holding a package.xml.
    """
    return load_urdf_with_sources(
        path,
        mesh_root,
        tip_link=tip_link,
        package_dirs=package_dirs,
        max_spheres=max_spheres,
        min_spheres=min_spheres,
        base_transform=base_transform,
    ).model


# ======================================================================== sphere file output
def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _rounded_geometry(geometry: LinkGeometry) -> tuple[list[list[float]], list[float]]:
    """Centres rounded to 1 um and radii grown so the rounding cannot uncover a point."""
    centres = np.round(geometry.centres, 6)
    # Rounding moves a centre by at most sqrt(3)/2 um; adding 1 um then rounding up covers it.
    radii = np.ceil((geometry.radii + 1e-6) * 1e6) / 1e6
    return centres.tolist(), radii.tolist()


def sphere_file_data(loaded: LoadedUrdf, *, provenance: str, command: str) -> dict[str, object]:
    """JSON-ready sphere file content for a loaded URDF."""
    links = {}
    for name, geometry in zip(loaded.model.link_names, loaded.model.link_geometry, strict=True):
        centres, radii = _rounded_geometry(geometry)
        sources = [
            {"mesh": _relative_to(path, loaded.mesh_root), "sha256": _sha256(path)}
            for path in loaded.mesh_sources[name]
        ]
        links[name] = {"centres": centres, "radii": radii, "sources": sources}
    return {
        "format": SPHERE_FILE_FORMAT,
        "robot": loaded.model.name,
        "provenance": provenance,
        "regenerate": command,
        "frame": "centres in metres in each link's own frame",
        "links": links,
    }


def _relative_to(path: Path, root: Path) -> str:
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return path.as_posix()


def _dumps(data: Mapping[str, object]) -> str:
    """Indented JSON with each list of numbers kept on one line, for readable diffs."""
    text = json.dumps(data, indent=1)
    return (
        re.sub(r"\[\s+([-0-9.eE+,\s]+?)\s+\]", lambda m: f"[{' '.join(m[1].split())}]", text) + "\n"
    )


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m common.urdf",
        description="Fit collision spheres to the meshes of a URDF and write them as JSON.",
    )
    parser.add_argument("--urdf", required=True, type=Path, help="URDF file to read")
    parser.add_argument(
        "--mesh-root",
        type=Path,
        default=None,
        help="package folder the package:// mesh paths resolve against "
        "(default: nearest folder above the URDF with a package.xml)",
    )
    parser.add_argument("--out", required=True, type=Path, help="JSON file to write")
    parser.add_argument(
        "--tip-link",
        default=None,
        help="last link of the chain (default: the leaf reached through the most joints)",
    )
    parser.add_argument("--max-spheres", type=int, default=5, help="spheres per link, at most")
    parser.add_argument("--min-spheres", type=int, default=1, help="spheres per link, at least")
    parser.add_argument(
        "--description",
        default=None,
        help="what the meshes are, for the provenance note (default: the robot name from the URDF)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point; returns the process exit status."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = _build_parser()
    args = parser.parse_args(args_list)
    try:
        loaded = load_urdf_with_sources(
            args.urdf,
            args.mesh_root,
            tip_link=args.tip_link,
            max_spheres=args.max_spheres,
            min_spheres=args.min_spheres,
        )
    except UrdfError as exc:
        parser.error(str(exc))
    description = args.description or f"the URDF description {loaded.model.name!r}"
    provenance = (
        f"Derived by bounding-sphere fitting (principal-axis slabs, common.urdf) of the "
        f"collision meshes of {description}. Every mesh vertex and triangle is inside a sphere. "
        "Regenerate from the repository root with the 'regenerate' command."
    )
    command = shlex.join(["python", "-m", "common.urdf", *args_list])
    data = sphere_file_data(loaded, provenance=provenance, command=command)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(_dumps(data), encoding="utf-8")
    logger.info("wrote %s", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
