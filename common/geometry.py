"""Geometry shared by the simulator, perception and safety services.

Everything is vectorised numpy in float64 and in SI units (metres). The cell frame is z up
with the robot base at the origin. Camera poses follow the optical convention: +z forward,
+x right, +y down, and a pose is always the camera-to-cell transform ``T_cell_from_camera``.

Bodies are approximated by two primitive kinds, held as frozen dataclasses of arrays:

- `Spheres` (centres, radii): the robot's link spheres;
- `Capsules` (segment ends a and b, radii): the worker's limbs, tools.

Signed surface distances are negative when primitives interpenetrate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Below this squared length a segment is treated as a point; far below any body dimension.
_DEGENERATE_SQ = 1e-18
# Relative threshold on the cross-term determinant below which two segments are parallel.
_PARALLEL_REL = 1e-12


# ---------------------------------------------------------------------------------------------
# Rigid transforms
# ---------------------------------------------------------------------------------------------


def make_transform(rotation: ArrayLike, translation: ArrayLike) -> FloatArray:
    """Build a 4x4 homogeneous transform from a 3x3 rotation and a translation."""
    transform = np.eye(4)
    transform[:3, :3] = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    transform[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return transform


def invert_transform(transform: ArrayLike) -> FloatArray:
    """Invert a rigid transform using the transpose of its rotation (exact, no LU)."""
    t = np.asarray(transform, dtype=np.float64)
    rotation_t = t[:3, :3].T
    return make_transform(rotation_t, -rotation_t @ t[:3, 3])


def transform_points(transform: ArrayLike, points: ArrayLike) -> FloatArray:
    """Apply a 4x4 rigid transform to points of shape (..., 3)."""
    t = np.asarray(transform, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ t[:3, :3].T + t[:3, 3]


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rotation R = Rz(yaw) Ry(pitch) Rx(roll): fixed-axis x, then y, then z (the ROS order)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """Camera-to-cell pose of a camera at `eye` whose optical axis (+z) points at `target`.

    `up` is the cell direction that appears upwards in the image (image +y is down). It must
    not be parallel to the viewing direction.
    """
    eye_v = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye_v
    norm = np.linalg.norm(forward)
    if norm == 0.0:
        raise ValueError("look_at: eye and target coincide")
    forward /= norm
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right_norm = np.linalg.norm(right)
    if right_norm < 1e-9:
        raise ValueError("look_at: up is parallel to the viewing direction")
    right /= right_norm
    down = np.cross(forward, right)
    return make_transform(np.column_stack((right, down, forward)), eye_v)


# ---------------------------------------------------------------------------------------------
# Primitive collections
# ---------------------------------------------------------------------------------------------


def _frozen_array(values: ArrayLike, shape_tail: tuple[int, ...], name: str) -> FloatArray:
    """Copy `values` to a read-only float64 array of shape (N, *shape_tail)."""
    array = np.array(values, dtype=np.float64, copy=True)
    if array.ndim == len(shape_tail):
        array = array.reshape((1, *shape_tail)) if array.size else array.reshape((0, *shape_tail))
    if array.shape[1:] != shape_tail:
        raise ValueError(f"{name}: expected shape (N, {shape_tail}), got {array.shape}")
    array.setflags(write=False)
    return array


def _frozen_radii(values: ArrayLike, count: int, name: str) -> FloatArray:
    """Radii broadcast to (count,), read-only, all non-negative."""
    radii = np.array(np.broadcast_to(np.asarray(values, dtype=np.float64), (count,)), copy=True)
    if np.any(radii < 0.0):
        raise ValueError(f"{name}: radii must be non-negative")
    radii.setflags(write=False)
    return radii


@dataclass(frozen=True, eq=False)
class Spheres:
    """N spheres: centres (N, 3) and radii (N,). A scalar radius is broadcast."""

    centres: FloatArray
    radii: FloatArray

    def __post_init__(self) -> None:
        centres = _frozen_array(self.centres, (3,), "Spheres.centres")
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "radii", _frozen_radii(self.radii, len(centres), "Spheres"))

    def __len__(self) -> int:
        return len(self.centres)

    def transformed(self, transform: ArrayLike) -> Spheres:
        """The same spheres moved by a rigid transform."""
        return Spheres(transform_points(transform, self.centres), self.radii)


@dataclass(frozen=True, eq=False)
class Capsules:
    """N capsules: segment ends a (N, 3) and b (N, 3), radii (N,). a == b makes a sphere."""

    a: FloatArray
    b: FloatArray
    radii: FloatArray

    def __post_init__(self) -> None:
        a = _frozen_array(self.a, (3,), "Capsules.a")
        b = _frozen_array(self.b, (3,), "Capsules.b")
        if a.shape != b.shape:
            raise ValueError("Capsules: a and b must have the same shape")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "radii", _frozen_radii(self.radii, len(a), "Capsules"))

    def __len__(self) -> int:
        return len(self.a)

    def transformed(self, transform: ArrayLike) -> Capsules:
        """The same capsules moved by a rigid transform."""
        return Capsules(
            transform_points(transform, self.a), transform_points(transform, self.b), self.radii
        )


class ClosestPair(NamedTuple):
    """The closest pair between two sets of primitives.

    `distance` is the signed surface distance (negative = penetration); `index_a`/`index_b`
    name the primitives in the first and second set; `point_a`/`point_b` are the closest
    surface points (when penetrating, the deepest points along the same line).
    """

    distance: float
    index_a: int
    index_b: int
    point_a: FloatArray
    point_b: FloatArray


# ---------------------------------------------------------------------------------------------
# Point distances
# ---------------------------------------------------------------------------------------------


def closest_points_on_segments(
    points: ArrayLike, a: ArrayLike, b: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Closest points on segments [a, b] to `points`, all broadcast over leading axes.

    Returns (closest points (..., 3), segment parameter in [0, 1] (...)).
    """
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    ab = np.asarray(b, dtype=np.float64) - a
    length_sq = np.einsum("...i,...i->...", ab, ab)
    # A zero-length segment is a point: any parameter works, 0 keeps the division finite.
    safe_length_sq = np.where(length_sq > _DEGENERATE_SQ, length_sq, 1.0)
    s = np.einsum("...i,...i->...", p - a, ab) / safe_length_sq
    s = np.clip(np.where(length_sq > _DEGENERATE_SQ, s, 0.0), 0.0, 1.0)
    return a + s[..., None] * ab, s


def point_segment_distance(points: ArrayLike, a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Euclidean distance from points to segments [a, b], broadcast over leading axes."""
    closest, _ = closest_points_on_segments(points, a, b)
    return np.linalg.norm(np.asarray(points, dtype=np.float64) - closest, axis=-1)


def points_to_spheres_distance(points: ArrayLike, spheres: Spheres) -> FloatArray:
    """Signed surface distance (P, N) from P points to N spheres."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    offsets = p[:, None, :] - spheres.centres[None, :, :]
    return np.linalg.norm(offsets, axis=-1) - spheres.radii[None, :]


def points_to_capsules_distance(points: ArrayLike, capsules: Capsules) -> FloatArray:
    """Signed surface distance (P, N) from P points to N capsules."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    axis_distance = point_segment_distance(
        p[:, None, :], capsules.a[None, :, :], capsules.b[None, :, :]
    )
    return axis_distance - capsules.radii[None, :]


def _min_over_columns(distances: FloatArray) -> tuple[FloatArray, NDArray[np.intp]]:
    """Row-wise minimum and its column; rows of an empty matrix give (inf, -1)."""
    if distances.shape[1] == 0:
        rows = distances.shape[0]
        return np.full(rows, np.inf), np.full(rows, -1, dtype=np.intp)
    index = np.argmin(distances, axis=1)
    return distances[np.arange(distances.shape[0]), index], index


def points_to_spheres_min_distance(
    points: ArrayLike, spheres: Spheres
) -> tuple[FloatArray, NDArray[np.intp]]:
    """Per point, the signed distance to the nearest sphere and that sphere's index."""
    return _min_over_columns(points_to_spheres_distance(points, spheres))


def points_to_capsules_min_distance(
    points: ArrayLike, capsules: Capsules
) -> tuple[FloatArray, NDArray[np.intp]]:
    """Per point, the signed distance to the nearest capsule and that capsule's index."""
    return _min_over_columns(points_to_capsules_distance(points, capsules))


# ---------------------------------------------------------------------------------------------
# Segment-segment distance
# ---------------------------------------------------------------------------------------------


def _dot(u: FloatArray, v: FloatArray) -> FloatArray:
    return np.einsum("...i,...i->...", u, v)


def _safe_ratio(num: FloatArray, den: FloatArray) -> FloatArray:
    """num / den where den > 0, else 0; callers only use the result where den > 0."""
    positive = den > 0.0
    return np.where(positive, num / np.where(positive, den, 1.0), 0.0)


def closest_points_segment_segment(
    p1: ArrayLike, q1: ArrayLike, p2: ArrayLike, q2: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Closest points between segments [p1, q1] and [p2, q2], broadcast over leading axes.

    Handles degenerate (zero-length) and parallel segments. For parallel segments the
    minimum distance is unique but the pair is not; one valid pair is returned. Segments
    within 1e-6 rad of parallel take that path too, which errs by at most length * 1e-6.
    Returns (distance (...), closest point on the first (..., 3), on the second (..., 3)).
    """
    p1, q1, p2, q2 = (np.asarray(x, dtype=np.float64) for x in (p1, q1, p2, q2))
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    len1 = _dot(d1, d1)
    len2 = _dot(d2, d2)
    cross = _dot(d1, d2)
    proj1 = _dot(d1, r)
    proj2 = _dot(d2, r)
    point1 = len1 <= _DEGENERATE_SQ
    point2 = len2 <= _DEGENERATE_SQ
    len1 = np.where(point1, 0.0, len1)
    len2 = np.where(point2, 0.0, len2)

    # Unconstrained minimiser on the first segment; parallel lines pick s = 0 and let the
    # clamped re-projections below find the true minimum distance.
    denom = len1 * len2 - cross * cross
    parallel = denom <= _PARALLEL_REL * len1 * len2
    s = np.clip(_safe_ratio(cross * proj2 - proj1 * len2, np.where(parallel, 0.0, denom)), 0, 1)
    # Best t for that s, then clamp t and re-solve s for the clamped t.
    t = _safe_ratio(cross * s + proj2, len2)
    t_clamped = np.clip(t, 0.0, 1.0)
    s = np.where(t != t_clamped, np.clip(_safe_ratio(cross * t_clamped - proj1, len1), 0, 1), s)
    t = t_clamped
    # Degenerate segments: a point against the other segment.
    s = np.where(point1, 0.0, s)
    t = np.where(point1 & ~point2, np.clip(_safe_ratio(proj2, len2), 0.0, 1.0), t)
    s = np.where(point2 & ~point1, np.clip(_safe_ratio(-proj1, len1), 0.0, 1.0), s)
    t = np.where(point2, 0.0, t)

    c1 = p1 + s[..., None] * d1
    c2 = p2 + t[..., None] * d2
    return np.linalg.norm(c1 - c2, axis=-1), c1, c2


def segment_segment_distance(
    p1: ArrayLike, q1: ArrayLike, p2: ArrayLike, q2: ArrayLike
) -> FloatArray:
    """Distance between segments [p1, q1] and [p2, q2], broadcast over leading axes."""
    return closest_points_segment_segment(p1, q1, p2, q2)[0]


# ---------------------------------------------------------------------------------------------
# Closest pairs between primitive sets
# ---------------------------------------------------------------------------------------------


def _perpendicular(axis_a: FloatArray, axis_b: FloatArray) -> FloatArray:
    """A unit vector perpendicular to both axes where possible, to one of them otherwise."""
    both = np.cross(axis_a, axis_b)
    norm = float(np.linalg.norm(both))
    if norm > 1e-12:
        return both / norm
    axis = axis_a if np.linalg.norm(axis_a) > 1e-12 else axis_b
    if np.linalg.norm(axis) <= 1e-12:
        return np.array([0.0, 0.0, 1.0])
    # Crossing with the basis vector least aligned with the axis is well conditioned.
    perpendicular = np.cross(axis, np.eye(3)[int(np.argmin(np.abs(axis)))])
    return perpendicular / np.linalg.norm(perpendicular)


def _surface_points(
    axis_point_a: FloatArray,
    axis_point_b: FloatArray,
    radius_a: float,
    radius_b: float,
    axis_a: FloatArray,
    axis_b: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Surface points of two rounded primitives along the line joining their axis points.

    When the axis points coincide (crossing axes) any direction perpendicular to both axes
    is a valid separating direction; it keeps both points on their surfaces.
    """
    offset = axis_point_b - axis_point_a
    norm = float(np.linalg.norm(offset))
    direction = offset / norm if norm > 1e-12 else _perpendicular(axis_a, axis_b)
    return axis_point_a + radius_a * direction, axis_point_b - radius_b * direction


def _empty_pair() -> ClosestPair:
    nan3 = np.full(3, np.nan)
    return ClosestPair(np.inf, -1, -1, nan3, nan3.copy())


def _pick_pair(
    axis_distances: FloatArray,
    radii_a: FloatArray,
    radii_b: FloatArray,
    axis_points_a: FloatArray,
    axis_points_b: FloatArray,
    axes_a: FloatArray,
    axes_b: FloatArray,
) -> ClosestPair:
    """Select the minimum of an (N, M) table of axis distances minus radii.

    `axes_a` (N, 3) and `axes_b` (M, 3) are segment directions (zero for spheres).
    """
    surface = axis_distances - radii_a[:, None] - radii_b[None, :]
    i, j = np.unravel_index(int(np.argmin(surface)), surface.shape)
    point_a, point_b = _surface_points(
        axis_points_a[i, j],
        axis_points_b[i, j],
        float(radii_a[i]),
        float(radii_b[j]),
        axes_a[i],
        axes_b[j],
    )
    return ClosestPair(float(surface[i, j]), int(i), int(j), point_a, point_b)


def capsules_to_spheres_min_distance(capsules: Capsules, spheres: Spheres) -> ClosestPair:
    """Closest pair between any capsule and any sphere (signed; index_a is the capsule)."""
    if len(capsules) == 0 or len(spheres) == 0:
        return _empty_pair()
    centres = np.broadcast_to(spheres.centres[None, :, :], (len(capsules), len(spheres), 3))
    on_axis, _ = closest_points_on_segments(centres, capsules.a[:, None, :], capsules.b[:, None, :])
    axis_distances = np.linalg.norm(centres - on_axis, axis=-1)
    return _pick_pair(
        axis_distances,
        capsules.radii,
        spheres.radii,
        on_axis,
        centres,
        capsules.b - capsules.a,
        np.zeros_like(spheres.centres),
    )


def capsules_to_capsules_min_distance(first: Capsules, second: Capsules) -> ClosestPair:
    """Closest pair between any capsule of `first` and any capsule of `second` (signed)."""
    if len(first) == 0 or len(second) == 0:
        return _empty_pair()
    axis_distances, on_first, on_second = closest_points_segment_segment(
        first.a[:, None, :], first.b[:, None, :], second.a[None, :, :], second.b[None, :, :]
    )
    return _pick_pair(
        axis_distances,
        first.radii,
        second.radii,
        on_first,
        on_second,
        first.b - first.a,
        second.b - second.a,
    )
