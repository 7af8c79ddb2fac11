"""Analytic ray-cast renderer and sensor models for the simulated cameras.

`DepthRenderer` ray-casts the static scene once per camera and caches its depth and id images.
Each frame it draws only the moving primitives, each inside its screen-space bounding
rectangle, and z-min composites them over a copy of the cache. Spheres and capsules (the
robot, the workers, the tools' shafts) are drawn by the compiled loops of `raster`, which
are bit-identical to the NumPy formulation here; that formulation draws the other shapes
and is the kernels' reference. Depth is the distance along the optical axis (metres,
float32, inf where nothing is hit); ids are int16 (0 = nothing).

Per-pixel rays have a unit optical-z component, d = (x_u, y_v, 1), so a ray parameter is the
depth itself, and every dot product d . p splits into a column term x_u p_x plus a row term
y_v p_y + p_z: one broadcast addition instead of a (H, W, 3) product.

`DepthSensor` and `ThermalSensor` turn ideal images into what the devices report. Random
fields are drawn once into banks and read at a random offset (and sign) per frame, which
keeps the per-frame cost to a few array passes. Successive frames are then shifted copies of
one field: each pixel still sees independent draws over time, and only a search for shifted
copies across whole frames would notice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.geometry import Capsules, FloatArray
from services.workcell_sim import raster
from services.workcell_sim.cameras import CameraSpec, DepthNoise, ThermalNoise
from services.workcell_sim.scene import ShapeSet, StaticScene

F32 = NDArray[np.float32]
Rect = tuple[int, int, int, int]  # rows v0:v1, columns u0:u1
_Bounds = tuple[NDArray[np.intp], NDArray[np.bool_]]  # rectangles (N, 4), wholly ahead (N,)

# Hits closer than this to the optical centre (and shapes wholly behind it) are ignored.
NEAR_M = 1e-3
_NEAR_F32 = np.float32(NEAR_M)  # as NumPy compares a float32 image with NEAR_M


class _PixelGrid:
    """Separable per-pixel ray terms of one camera, float32."""

    def __init__(self, camera: CameraSpec) -> None:
        k = camera.intrinsics
        self.width, self.height = k.width, k.height
        self.fx, self.fy, self.cx, self.cy = k.fx, k.fy, k.cx, k.cy
        self.xs = ((np.arange(k.width) - k.cx) / k.fx).astype(np.float32)
        self.ys = ((np.arange(k.height) - k.cy) / k.fy).astype(np.float32)
        self.dd = (1.0 + self.xs[None, :] ** 2 + self.ys[:, None] ** 2).astype(np.float32)
        self.inv_dd = (1.0 / self.dd).astype(np.float32)
        self.full: Rect = (0, k.height, 0, k.width)

    @property
    def bounds_terms(self) -> tuple[float, ...]:
        """(fx, cx, width, fy, cy, height), as the compiled bounds take them."""
        return (self.fx, self.cx, float(self.width), self.fy, self.cy, float(self.height))

    @property
    def norms(self) -> tuple[F32, F32]:
        """|d|^2 and 1 / |d|^2 per pixel, as the compiled kernels take them."""
        return self.dd, self.inv_dd

    def dot(self, rect: Rect, p: list[float]) -> F32:
        """d . p for every pixel of `rect` (p as Python floats keeps the result float32)."""
        v0, v1, u0, u1 = rect
        return np.add.outer(self.ys[v0:v1] * p[1] + p[2], self.xs[u0:u1] * p[0])

    def dot_terms(self, vectors: FloatArray) -> _DotTerms:
        """Row and column terms of d . p for N vectors at once (N, H) and (N, W)."""
        v = np.asarray(vectors, dtype=np.float64).reshape(-1, 3)
        rows = (self.ys[None, :] * v[:, 1:2] + v[:, 2:3]).astype(np.float32)
        cols = (self.xs[None, :] * v[:, 0:1]).astype(np.float32)
        return _DotTerms(rows, cols)


@dataclass(frozen=True)
class _DotTerms:
    rows: F32
    cols: F32

    def at(self, i: int, rect: Rect) -> F32:
        """d . p_i over the pixels of `rect`."""
        v0, v1, u0, u1 = rect
        return np.add.outer(self.rows[i, v0:v1], self.cols[i, u0:u1])

    def take(self, indices: NDArray[np.intp]) -> _DotTerms:
        return _DotTerms(self.rows[indices], self.cols[indices])


# ---------------------------------------------------------------------------------------------
# Screen-space bounds
# ---------------------------------------------------------------------------------------------


def _axis_extent(
    lateral: FloatArray,
    depth: FloatArray,
    radius: FloatArray,
    focal: float,
    centre: float,
    size: int,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Pixel range [start, stop) covering spheres along one image axis (spheres ahead only).

    The extreme rays are the tangents from the optical centre to the sphere's circle in the
    plane of this axis and the optical axis, so the bound is exact, plus a one-pixel margin.
    """
    rho = np.hypot(lateral, depth)
    half = np.arcsin(np.clip(radius / np.maximum(rho, 1e-12), 0.0, 1.0))
    angle = np.arctan2(lateral, depth)
    # Ahead spheres span less than +-90 deg; the clip only keeps tan finite (tan 1.5 = 14
    # focal lengths lies outside any image, so clipping never shrinks the bound on screen).
    low = focal * np.tan(np.clip(angle - half, -1.5, 1.5)) + centre
    high = focal * np.tan(np.clip(angle + half, -1.5, 1.5)) + centre
    start = np.clip(np.floor(low) - 1, 0, size).astype(np.intp)
    stop = np.clip(np.floor(high) + 2, 0, size).astype(np.intp)
    return start, stop


def _sphere_rects(
    grid: _PixelGrid, centres: FloatArray, radii: FloatArray
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Rectangles (N, 4) of camera-frame spheres, and whether each lies wholly ahead.

    A sphere that straddles the plane of the optical centre gets the full image; one wholly
    behind gets an empty rectangle.
    """
    x, y, z = centres[:, 0], centres[:, 1], centres[:, 2]
    ahead = z - radii > NEAR_M
    safe_z = np.where(ahead, z, 1.0)
    u0, u1 = _axis_extent(x, safe_z, radii, grid.fx, grid.cx, grid.width)
    v0, v1 = _axis_extent(y, safe_z, radii, grid.fy, grid.cy, grid.height)
    rects = np.column_stack((v0, v1, u0, u1))
    rects[~ahead] = grid.full
    rects[z + radii <= NEAR_M] = 0
    return rects, ahead


def _capsule_rects(
    grid: _PixelGrid, a: FloatArray, b: FloatArray, radii: FloatArray
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Rectangles of capsules: a capsule's silhouette is the hull of its end spheres'."""
    rect_a, ahead_a = _sphere_rects(grid, a, radii)
    rect_b, ahead_b = _sphere_rects(grid, b, radii)
    rects = np.column_stack(
        (
            np.minimum(rect_a[:, 0], rect_b[:, 0]),
            np.maximum(rect_a[:, 1], rect_b[:, 1]),
            np.minimum(rect_a[:, 2], rect_b[:, 2]),
            np.maximum(rect_a[:, 3], rect_b[:, 3]),
        )
    )
    ahead = ahead_a & ahead_b
    behind = (a[:, 2] + radii <= NEAR_M) & (b[:, 2] + radii <= NEAR_M)
    # One end ahead and the other not: the projection is unbounded, draw everywhere.
    rects[~ahead] = grid.full
    rects[behind] = 0
    return rects, ahead


_UNIT_CORNERS = np.array(
    [[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)]
)


def _box_rects(
    grid: _PixelGrid, centres: FloatArray, rotations: FloatArray, half: FloatArray
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Rectangles of camera-frame oriented boxes from their projected corners."""
    offsets = _UNIT_CORNERS[None, :, :] * half[:, None, :]
    corners = centres[:, None, :] + np.einsum("nij,nkj->nki", rotations, offsets)
    z = corners[..., 2]
    ahead = np.all(z > NEAR_M, axis=1)
    safe_z = np.where(z > NEAR_M, z, 1.0)
    u = grid.fx * corners[..., 0] / safe_z + grid.cx
    v = grid.fy * corners[..., 1] / safe_z + grid.cy
    rects = np.column_stack(
        (
            np.clip(np.floor(v.min(axis=1)) - 1, 0, grid.height),
            np.clip(np.floor(v.max(axis=1)) + 2, 0, grid.height),
            np.clip(np.floor(u.min(axis=1)) - 1, 0, grid.width),
            np.clip(np.floor(u.max(axis=1)) + 2, 0, grid.width),
        )
    ).astype(np.intp)
    rects[~ahead] = grid.full
    rects[np.all(z <= NEAR_M, axis=1)] = 0
    return rects, ahead


# ---------------------------------------------------------------------------------------------
# Ray-primitive intersections: camera frame, rays t d from the origin, NaN = miss
# ---------------------------------------------------------------------------------------------


class _SpherePass:
    """Spheres (centres c, radii r): t = (d.c - sqrt((d.c)^2 - |d|^2 (|c|^2 - r^2))) / |d|^2."""

    def __init__(self, grid: _PixelGrid, centres: FloatArray, radii: FloatArray) -> None:
        self.grid = grid
        self.dc = grid.dot_terms(centres)
        self.k = (np.einsum("ij,ij->i", centres, centres) - radii * radii).tolist()

    def hit(self, i: int, rect: Rect) -> F32:
        v0, v1, u0, u1 = rect
        dc = self.dc.at(i, rect)
        disc = dc * dc
        disc -= self.grid.dd[v0:v1, u0:u1] * self.k[i]
        np.sqrt(disc, out=disc)
        dc -= disc
        dc *= self.grid.inv_dd[v0:v1, u0:u1]
        return dc


class _SegmentPass:
    """Capsules and flat-ended cylinders around segments a -> b of radius r.

    The lateral surface: with ba = b - a, rays p = t d hit where the distance to the axis is
    r, i.e. qa t^2 - 2 nqb t + qc = 0 with qa = |ba|^2 |d|^2 - (d.ba)^2, nqb = d.w for the
    constant w = |ba|^2 a - (a.ba) ba, qc = |ba|^2 (|a|^2 - r^2) - (a.ba)^2. The hit's axial
    coordinate y = (p - a).ba tells the body (0 < y < |ba|^2) from the ends.
    """

    def __init__(self, grid: _PixelGrid, a: FloatArray, b: FloatArray, radii: FloatArray):
        self.grid = grid
        ba = b - a
        baba = np.einsum("ij,ij->i", ba, ba)
        a_ba = np.einsum("ij,ij->i", a, ba)
        aa = np.einsum("ij,ij->i", a, a)
        bb = np.einsum("ij,ij->i", b, b)
        self.d_ba = grid.dot_terms(ba)
        self.d_w = grid.dot_terms(baba[:, None] * a - a_ba[:, None] * ba)
        self.d_a = grid.dot_terms(a)
        self.baba = baba.tolist()
        self.a_ba = a_ba.tolist()
        self.qc = (baba * (aa - radii * radii) - a_ba * a_ba).tolist()
        self.k_a = (aa - radii * radii).astype(np.float32)
        self.k_b = (bb - radii * radii).astype(np.float32)

    def compiled_terms(self, indices: NDArray[np.intp]) -> tuple[F32, ...]:
        """The terms `raster.composite_capsules` takes, for the capsules at `indices`."""
        scalars = [np.float32(x)[indices] for x in (self.baba, self.a_ba, self.qc)]
        d_ba, d_w, d_a = (terms.take(indices) for terms in (self.d_ba, self.d_w, self.d_a))
        return (d_ba.rows, d_ba.cols, d_w.rows, d_w.cols, d_a.rows, d_a.cols, *scalars,
                self.k_a[indices], self.k_b[indices])  # fmt: skip

    def _lateral(self, i: int, rect: Rect) -> tuple[F32, F32, F32, F32, F32]:
        """(t, axial y, d.ba, qa, nqb) of the first lateral hit."""
        v0, v1, u0, u1 = rect
        d_ba = self.d_ba.at(i, rect)
        nqb = self.d_w.at(i, rect)
        qa = self.grid.dd[v0:v1, u0:u1] * self.baba[i]
        qa -= d_ba * d_ba
        root = nqb * nqb
        root -= qa * self.qc[i]
        np.sqrt(root, out=root)
        t = nqb - root
        t /= qa
        axial = t * d_ba
        axial -= self.a_ba[i]
        return t, axial, d_ba, qa, nqb

    def capsule_hit(self, i: int, rect: Rect) -> F32:
        v0, v1, u0, u1 = rect
        t, axial, d_ba, _, _ = self._lateral(i, rect)
        past_a = axial > 0.0
        body = axial < self.baba[i]
        body &= past_a
        # Off the body the first hit can only be on the end sphere on the hit's side.
        d_a = self.d_a.at(i, rect)
        dc = np.where(past_a, d_a + d_ba, d_a)
        disc = dc * dc
        disc -= self.grid.dd[v0:v1, u0:u1] * np.where(past_a, self.k_b[i], self.k_a[i])
        np.sqrt(disc, out=disc)
        dc -= disc
        dc *= self.grid.inv_dd[v0:v1, u0:u1]
        return np.where(body, t, dc)

    def cylinder_hit(self, i: int, rect: Rect) -> F32:
        t, axial, d_ba, qa, nqb = self._lateral(i, rect)
        baba = self.baba[i]
        body = (axial > 0.0) & (axial < baba)
        # A ray entering through an end moves towards the other: rising axial means end a.
        # (The sign of d.ba, unlike the lateral hit, is defined for rays along the axis.)
        cap_axial = np.where(d_ba > 0.0, np.float32(0.0), np.float32(baba))
        t_cap = (cap_axial + self.a_ba[i]) / d_ba
        # The cap plane is crossed inside the cylinder iff the axis-distance quadratic is
        # not positive there; evaluated directly, this holds for rays along the axis too.
        inside = (qa * t_cap - 2.0 * nqb) * t_cap + self.qc[i] <= 0.0
        return np.where(body, t, np.where(inside, t_cap, np.float32(np.nan)))


def _hit_box(
    grid: _PixelGrid, rect: Rect, centre: FloatArray, rotation: FloatArray, half: list[float]
) -> F32:
    """Slab test in the box frame, where the ray origin is -R^T c and directions R^T d."""
    origin = (-(rotation.T @ centre)).tolist()
    slabs = []
    for axis in range(3):
        inv = 1.0 / grid.dot(rect, rotation[:, axis].tolist())
        t1 = (-half[axis] - origin[axis]) * inv
        t2 = (half[axis] - origin[axis]) * inv
        slabs.append((np.minimum(t1, t2), np.maximum(t1, t2)))
    t_min = np.maximum(np.maximum(slabs[0][0], slabs[1][0]), slabs[2][0])
    t_max = np.minimum(np.minimum(slabs[0][1], slabs[1][1]), slabs[2][1])
    return np.where(t_min <= t_max, t_min, np.float32(np.nan))


def _hit_plane(grid: _PixelGrid, rect: Rect, point: list[float], normal: list[float]) -> F32:
    offset = normal[0] * point[0] + normal[1] * point[1] + normal[2] * point[2]
    return offset / grid.dot(rect, normal)


# ---------------------------------------------------------------------------------------------
# Drawing
# ---------------------------------------------------------------------------------------------


class _Canvas:
    """Depth and id images being drawn, plus the union of the rectangles touched."""

    def __init__(self, depth: F32, ids: NDArray[np.int16]) -> None:
        self.depth = depth
        self.ids = ids
        height, width = depth.shape
        self.dirty = [height, 0, width, 0]

    def composite(self, rect: Rect, t: F32, object_id: int, check_ahead: bool) -> None:
        v0, v1, u0, u1 = rect
        view = self.depth[v0:v1, u0:u1]
        closer = t < view  # NaN misses compare False
        if check_ahead:
            closer &= t > NEAR_M
        np.copyto(view, t, where=closer)
        np.copyto(self.ids[v0:v1, u0:u1], np.int16(object_id), where=closer)
        self._grow(v0, v1, u0, u1)

    def touch(self, rects: NDArray[np.intp]) -> None:
        """Mark rectangles (n, 4) drawn by a compiled kernel."""
        if len(rects):
            self._grow(rects[:, 0].min(), rects[:, 1].max(), rects[:, 2].min(), rects[:, 3].max())

    def _grow(self, v0: int, v1: int, u0: int, u1: int) -> None:
        d = self.dirty
        d[0], d[1], d[2], d[3] = min(d[0], v0), max(d[1], v1), min(d[2], u0), max(d[3], u1)

    def dirty_rect(self) -> Rect | None:
        """The union of drawn rectangles, or None when nothing was drawn."""
        v0, v1, u0, u1 = self.dirty
        return (v0, v1, u0, u1) if v1 > v0 and u1 > u0 else None


class _ShapeDrawer:
    """Draws shape sets as seen from one camera.

    `compiled` draws spheres and capsules with the kernels of `raster`, else with the NumPy
    formulation they are bit-identical to; cylinders, boxes and planes (few, and but for the
    tools' boxes static) always take the NumPy formulation.
    """

    def __init__(self, camera: CameraSpec, compiled: bool = True) -> None:
        self.grid = _PixelGrid(camera)
        self.compiled = compiled
        pose = camera.pose_camera_from_cell
        self._rotation = pose[:3, :3]
        self._translation = pose[:3, 3]

    def _to_camera(self, points: FloatArray) -> FloatArray:
        return points @ self._rotation.T + self._translation

    def draw(self, shapes: ShapeSet, canvas: _Canvas, clip: bool = True) -> None:
        """Composite every primitive; clip=False tests every pixel (the reference path)."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            self._draw_spheres(shapes, canvas, clip)
            self._draw_segments(shapes.capsules, shapes.capsule_ids, True, canvas, clip)
            self._draw_segments(shapes.cylinders, shapes.cylinder_ids, False, canvas, clip)
            self._draw_boxes(shapes, canvas, clip)
            self._draw_planes(shapes, canvas)

    def _visible(
        self, bounds: tuple[NDArray[np.intp], NDArray[np.bool_]], clip: bool
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_]]:
        """Indices, rectangles (n, 4) and behind-the-camera tests of every visible shape."""
        rects, ahead = bounds
        if not clip:
            rects = np.tile(np.array(self.grid.full, dtype=np.intp), (len(rects), 1))
            ahead = np.zeros(len(rects), dtype=bool)
        shown = np.flatnonzero((rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2]))
        return shown, np.ascontiguousarray(rects[shown], dtype=np.intp), ~ahead[shown]

    def _sphere_bounds(self, centres: FloatArray, radii: FloatArray) -> _Bounds:
        if not self.compiled:
            return _sphere_rects(self.grid, centres, radii)
        rects, ahead = np.empty((len(radii), 4), dtype=np.intp), np.empty(len(radii), dtype=bool)
        raster.sphere_rects(_f64(centres), _f64(radii), self.grid.bounds_terms, NEAR_M,
                            rects, ahead)  # fmt: skip
        return rects, ahead

    def _capsule_bounds(self, a: FloatArray, b: FloatArray, radii: FloatArray) -> _Bounds:
        if not self.compiled:
            return _capsule_rects(self.grid, a, b, radii)
        rects, ahead = np.empty((len(radii), 4), dtype=np.intp), np.empty(len(radii), dtype=bool)
        raster.capsule_rects(_f64(a), _f64(b), _f64(radii), self.grid.bounds_terms, NEAR_M,
                             rects, ahead)  # fmt: skip
        return rects, ahead

    def _draw_spheres(self, shapes: ShapeSet, canvas: _Canvas, clip: bool) -> None:
        if not len(shapes.spheres):
            return
        centres = self._to_camera(shapes.spheres.centres)
        radii = shapes.spheres.radii
        spheres = _SpherePass(self.grid, centres, radii)
        shown, rects, checks = self._visible(self._sphere_bounds(centres, radii), clip)
        ids = shapes.sphere_ids
        if self.compiled:
            dc = spheres.dc.take(shown)
            k = np.float32(spheres.k)[shown]
            raster.composite_spheres(
                canvas.depth, canvas.ids, rects, ids[shown].astype(np.int16), checks, _NEAR_F32,
                dc.rows, dc.cols, k, *self.grid.norms,
            )  # fmt: skip
            canvas.touch(rects)
            return
        for i, rect, check in zip(shown.tolist(), rects.tolist(), checks.tolist(), strict=True):
            canvas.composite(tuple(rect), spheres.hit(i, tuple(rect)), int(ids[i]), check)

    def _draw_segments(
        self, segments: Capsules, ids: NDArray[np.int16], rounded: bool, canvas: _Canvas, clip: bool
    ) -> None:
        if not len(segments):
            return
        a, b = self._to_camera(segments.a), self._to_camera(segments.b)
        radii = segments.radii
        prepared = _SegmentPass(self.grid, a, b, radii)
        shown, rects, checks = self._visible(self._capsule_bounds(a, b, radii), clip)
        if self.compiled and rounded:
            terms = prepared.compiled_terms(shown)
            raster.composite_capsules(
                canvas.depth, canvas.ids, rects, ids[shown].astype(np.int16), checks, _NEAR_F32,
                *terms, *self.grid.norms,
            )  # fmt: skip
            canvas.touch(rects)
            return
        hit = prepared.capsule_hit if rounded else prepared.cylinder_hit
        for i, rect, check in zip(shown.tolist(), rects.tolist(), checks.tolist(), strict=True):
            canvas.composite(tuple(rect), hit(i, tuple(rect)), int(ids[i]), check)

    def _draw_boxes(self, shapes: ShapeSet, canvas: _Canvas, clip: bool) -> None:
        boxes = shapes.boxes
        if not len(boxes):
            return
        centres = self._to_camera(boxes.centres)
        rotations = np.einsum("ij,njk->nik", self._rotation, boxes.rotations)
        half = boxes.half_extents
        ids = shapes.box_ids.tolist()
        shown, rects, _ = self._visible(_box_rects(self.grid, centres, rotations, half), clip)
        for i, rect in zip(shown.tolist(), map(tuple, rects.tolist()), strict=True):
            t = _hit_box(self.grid, rect, centres[i], rotations[i], half[i].tolist())
            # A camera inside a box sees through it: only hits ahead count.
            canvas.composite(rect, t, ids[i], True)

    def _draw_planes(self, shapes: ShapeSet, canvas: _Canvas) -> None:
        full = self.grid.full
        for point, normal, object_id in zip(
            self._to_camera(shapes.planes.points).tolist(),
            (shapes.planes.normals @ self._rotation.T).tolist(),
            shapes.plane_ids.tolist(),
            strict=True,
        ):
            canvas.composite(full, _hit_plane(self.grid, full, point, normal), object_id, True)


def _f64(values: FloatArray) -> NDArray[np.float64]:
    return np.ascontiguousarray(values, dtype=np.float64)


def _blank(camera: CameraSpec) -> _Canvas:
    shape = camera.intrinsics.shape
    return _Canvas(np.full(shape, np.inf, dtype=np.float32), np.zeros(shape, dtype=np.int16))


def render_full(
    camera: CameraSpec, shapes: ShapeSet, clip: bool = False, compiled: bool = False
) -> tuple[F32, NDArray[np.int16]]:
    """Render `shapes` from scratch, by default testing every primitive on every pixel with
    the NumPy formulation.

    The slow reference for the cached, rectangle-clipped, compiled `DepthRenderer`.
    """
    canvas = _blank(camera)
    _ShapeDrawer(camera, compiled).draw(shapes, canvas, clip=clip)
    return canvas.depth, canvas.ids


class DepthRenderer:
    """Renders depth along the optical axis and object ids for one camera.

    The static scene is ray-cast once at construction; `render` draws only the frame's
    dynamic shapes over a copy of that cache. `compiled=False` draws with the NumPy
    formulation instead (the same images, slower: for benchmarks and tests).
    """

    def __init__(
        self, camera: CameraSpec, static_scene: StaticScene | ShapeSet, compiled: bool = True
    ) -> None:
        self.camera = camera
        shapes = static_scene.shapes if isinstance(static_scene, StaticScene) else static_scene
        self._drawer = _ShapeDrawer(camera, compiled)
        canvas = _blank(camera)
        self._drawer.draw(shapes, canvas)
        canvas.depth.setflags(write=False)
        canvas.ids.setflags(write=False)
        self.static_depth: F32 = canvas.depth
        self.static_ids: NDArray[np.int16] = canvas.ids
        self.last_dirty_rect: Rect | None = None

    def render(
        self,
        dynamic: ShapeSet | None = None,
        out: tuple[F32, NDArray[np.int16]] | None = None,
    ) -> tuple[F32, NDArray[np.int16]]:
        """(depth in metres (H, W) float32, inf = no hit; object ids (H, W) int16, 0 = none).

        `out` reuses the caller's two images, which saves allocating them per frame.
        `last_dirty_rect` is then the rectangle outside which the images equal the cache.
        """
        if out is None:
            canvas = _Canvas(self.static_depth.copy(), self.static_ids.copy())
        else:
            np.copyto(out[0], self.static_depth)
            np.copyto(out[1], self.static_ids)
            canvas = _Canvas(*out)
        if dynamic is not None:
            self._drawer.draw(dynamic, canvas)
        self.last_dirty_rect = canvas.dirty_rect()
        return canvas.depth, canvas.ids


# ---------------------------------------------------------------------------------------------
# Sensors
# ---------------------------------------------------------------------------------------------


class _RandomBank:
    """A flat bank of random values read as images at random offsets."""

    def __init__(self, values: NDArray, shape: tuple[int, int], rng: np.random.Generator) -> None:
        self._values = values
        self._shape = shape
        self._size = shape[0] * shape[1]
        self._rng = rng

    @classmethod
    def pad_for(cls, shape: tuple[int, int]) -> int:
        """Bank slack: about a third of an image of distinct offsets."""
        return max(shape[0] * shape[1] // 3, 1024)

    def draw(self) -> NDArray:
        offset = int(self._rng.integers(0, len(self._values) - self._size + 1))
        return self._values[offset : offset + self._size].reshape(self._shape)


class _JumpDetector:
    """Marks the farther pixel of each 4-neighbour pair whose depths differ by > jump.

    Work buffers are kept between frames: fresh image-sized temporaries cost page faults
    that, on a virtual machine, can outweigh these cheap array passes.
    """

    # (later, earlier) index pairs of horizontal and of vertical neighbours.
    _PAIRS = (
        ((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
        ((slice(1, None), slice(None)), (slice(None, -1), slice(None))),
    )

    def __init__(self, shape: tuple[int, int], jump_m: float) -> None:
        height, width = shape
        self._jump = np.float32(jump_m)
        self._buffers = [
            (np.empty(pair_shape, dtype=np.float32), np.empty(pair_shape, dtype=bool))
            for pair_shape in ((height, width - 1), (height - 1, width))
        ]

    def mark(self, depth: F32, out: NDArray[np.bool_]) -> None:
        """OR the marks into `out`.

        Inf (no hit) beside a hit marks the inf pixel, which is missing anyway; inf beside
        inf gives NaN, which compares False.
        """
        for (later, earlier), (step, flag) in zip(self._PAIRS, self._buffers, strict=True):
            np.subtract(depth[later], depth[earlier], out=step)
            np.greater(step, self._jump, out=flag)
            out[later] |= flag
            np.less(step, -self._jump, out=flag)
            out[earlier] |= flag


class DepthSensor:
    """Turns ideal depth (metres) into a device frame: uint16 millimetres, 0 = no reading.

    Noise is Gaussian with sigma(z) = a + b z^2; readings are lost outside the camera's range,
    on the farther side of depth jumps, and at random (`DepthNoise.dropout`). Holds work
    buffers, so one instance serves one thread. `compiled` picks `raster.depth_readings`
    over the NumPy reference it is bit-identical to (the random draws are the same).
    """

    def __init__(self, camera: CameraSpec, rng: np.random.Generator, compiled: bool = True) -> None:
        if not isinstance(camera.noise, DepthNoise):
            raise ValueError(f"DepthSensor: {camera.camera_id} is not a depth camera")
        self.camera = camera
        self.compiled = compiled
        self.noise: DepthNoise = camera.noise
        self._rng = rng
        shape = camera.intrinsics.shape
        size = shape[0] * shape[1] + _RandomBank.pad_for(shape)
        self._normals = _RandomBank(rng.standard_normal(size, dtype=np.float32), shape, rng)
        drops = rng.random(size, dtype=np.float32) < self.noise.dropout
        self._drops = _RandomBank(drops, shape, rng)
        self._jumps = _JumpDetector(shape, self.noise.edge_jump_m)
        self._invalid = np.empty(shape, dtype=bool)
        self._flag = np.empty(shape, dtype=bool)
        self._work = np.empty(shape, dtype=np.float32)
        self._scaled = np.empty(shape, dtype=np.float32)

    def measure(self, depth_m: F32, out: NDArray[np.uint16] | None = None) -> NDArray[np.uint16]:
        """The device frame (H, W) uint16 mm for an ideal depth image in metres."""
        z = np.ascontiguousarray(depth_m, dtype=np.float32)
        dropped = self._drops.draw()
        # A random sign per frame doubles the distinct noise fields one bank yields.
        sign = 1.0 if self._rng.random() < 0.5 else -1.0
        normals = self._normals.draw()
        if out is None:
            out = np.empty(z.shape, dtype=np.uint16)
        if self.compiled:
            raster.depth_readings(z, dropped, normals, *self._reading_terms(sign), out)
        else:
            self._measure_reference(z, dropped, sign, normals, out)
        return out

    def _reading_terms(self, sign: float) -> tuple[np.float32, ...]:
        """jump, range, and the noise and mm terms, rounded to float32 as NumPy does."""
        noise, camera = self.noise, self.camera
        terms = (noise.edge_jump_m, camera.min_range_m, camera.max_range_m,
                 sign * noise.sigma_quad_per_m * 1000.0, sign * noise.sigma_const_m * 1000.0,
                 1000.0, 0.5)  # fmt: skip
        return tuple(np.float32(term) for term in terms)

    def _measure_reference(
        self, z: F32, dropped: NDArray[np.bool_], sign: float, normals: F32, out: NDArray[np.uint16]
    ) -> None:
        """The NumPy formulation `raster.depth_readings` is bit-identical to."""
        noise = self.noise
        invalid, flag, work, scaled = self._invalid, self._flag, self._work, self._scaled
        # inf (no hit) turns into NaN on the way; those pixels are invalid and zeroed anyway.
        with np.errstate(invalid="ignore"):
            np.copyto(invalid, dropped)
            self._jumps.mark(z, invalid)
            invalid |= np.less(z, self.camera.min_range_m, out=flag)
            invalid |= np.greater(z, self.camera.max_range_m, out=flag)
            np.multiply(z, sign * noise.sigma_quad_per_m * 1000.0, out=work)
            work *= z
            work += sign * noise.sigma_const_m * 1000.0
            work *= normals
            work += np.multiply(z, 1000.0, out=scaled)
            work += 0.5  # the cast below truncates: this rounds to the nearest millimetre
            np.copyto(work, 0.0, where=invalid)
            np.clip(work, 0.0, 65535.0, out=work)
        np.copyto(out, work, casting="unsafe")


class ThermalSensor:
    """Turns an id image into temperatures (deg C, float32) with white noise.

    `temperature_lut[id]` is each object's temperature; id 0 (nothing hit) reads the camera's
    ambient temperature whatever the table says. One instance serves one thread.
    """

    def __init__(self, camera: CameraSpec, rng: np.random.Generator) -> None:
        if not isinstance(camera.noise, ThermalNoise):
            raise ValueError(f"ThermalSensor: {camera.camera_id} is not a thermal camera")
        self.camera = camera
        self.noise: ThermalNoise = camera.noise
        shape = camera.intrinsics.shape
        size = shape[0] * shape[1] + _RandomBank.pad_for(shape)
        values = rng.standard_normal(size, dtype=np.float32) * np.float32(self.noise.sigma_c)
        self._noise = _RandomBank(values, shape, rng)
        # take() converts int16 indices to intp; converting into a kept buffer avoids a
        # fresh 8-byte-per-pixel temporary each frame.
        self._index = np.empty(shape, dtype=np.intp)

    def measure(
        self,
        ids: NDArray[np.int16],
        temperature_lut: NDArray,
        out: NDArray[np.float32] | None = None,
    ) -> F32:
        """Temperatures (H, W) float32 in deg C of an id image."""
        lut = np.asarray(temperature_lut, dtype=np.float32)
        if lut[0] != np.float32(self.noise.ambient_c):
            lut = lut.copy()
            lut[0] = self.noise.ambient_c
        np.copyto(self._index, ids)
        if out is None:
            out = np.empty(self._index.shape, dtype=np.float32)
        lut.take(self._index, out=out)
        out += self._noise.draw()
        return out
