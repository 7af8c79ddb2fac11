"""Compiled pixel loops of the renderer: ray-primitive hits composited in one pass.

`render.py` describes each primitive by separable float32 terms (a row term plus a column
term per dot product, see `_PixelGrid`); these kernels walk every pixel of each primitive's
rectangle, compute its hit and z-min composite it into the depth and id images, without the
image-sized temporaries and the per-primitive Python calls of the NumPy formulation.

They repeat the NumPy formulation operation by operation in float32 (`error_model="numpy"`,
no fastmath, so no fused multiply-adds or reordering), so their images are bit-identical to
it; `tests/unit/test_render.py` holds them to that, and the closed-loop proof depends on it,
since every depth value feeds perception. Primitives are drawn in index order, as a
sequence of NumPy composites would, so ties resolve the same way.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types

_F32_1D = types.Array(types.float32, 1, "C", readonly=True)
_F32_2D = types.Array(types.float32, 2, "C", readonly=True)
_F32_OUT = types.Array(types.float32, 2, "C")
_I16_OUT = types.Array(types.int16, 2, "C")
_RECTS = types.Array(types.intp, 2, "C", readonly=True)
_I16_1D = types.Array(types.int16, 1, "C", readonly=True)
_B_1D = types.Array(types.boolean, 1, "C", readonly=True)

# depth, ids, rects (n, 4), ids (n,), behind-the-camera test (n,), near
_CANVAS = (_F32_OUT, _I16_OUT, _RECTS, _I16_1D, _B_1D, types.float32)
_SPHERE_SIG = types.void(*_CANVAS, _F32_2D, _F32_2D, _F32_1D, _F32_2D, _F32_2D)
_CAPSULE_SIG = types.void(*_CANVAS, *(_F32_2D,) * 6, *(_F32_1D,) * 5, _F32_2D, _F32_2D)


@numba.njit(cache=True, nogil=True)
def _inside(rect, shape):  # pragma: no cover - compiled
    """The rectangle clamped to the image: the loops index without bounds checks, so a
    rectangle is never trusted to lie inside (the bounds in `render` are already clamped)."""
    height, width = shape
    v0, v1 = max(rect[0], 0), min(rect[1], height)
    u0, u1 = max(rect[2], 0), min(rect[3], width)
    return v0, v1, u0, u1


@numba.njit(_SPHERE_SIG, cache=True, nogil=True, error_model="numpy")
def composite_spheres(
    depth, ids, rects, object_ids, check_ahead, near, dc_rows, dc_cols, k, dd, inv_dd
):  # pragma: no cover - compiled
    """Spheres: t = (d.c - sqrt((d.c)^2 - |d|^2 k)) / |d|^2, k = |c|^2 - r^2."""
    for i in range(rects.shape[0]):
        v0, v1, u0, u1 = _inside(rects[i], depth.shape)
        k_i, object_id, check = k[i], object_ids[i], check_ahead[i]
        for v in range(v0, v1):
            row = dc_rows[i, v]
            for u in range(u0, u1):
                dc = row + dc_cols[i, u]
                disc = dc * dc - dd[v, u] * k_i
                t = (dc - np.sqrt(disc)) * inv_dd[v, u]
                if t < depth[v, u] and (not check or t > near):
                    depth[v, u] = t
                    ids[v, u] = object_id


@numba.njit(_CAPSULE_SIG, cache=True, nogil=True, error_model="numpy")
def composite_capsules(
    depth, ids, rects, object_ids, check_ahead, near,
    ba_rows, ba_cols, w_rows, w_cols, a_rows, a_cols, baba, a_ba, qc, k_a, k_b, dd, inv_dd,
):  # fmt: skip  # pragma: no cover - compiled
    """Capsules: the lateral hit where its axial coordinate lies on the body, else the end
    sphere on the hit's side (the quadratic of `render._SegmentPass`)."""
    zero = np.float32(0.0)
    for i in range(rects.shape[0]):
        v0, v1, u0, u1 = _inside(rects[i], depth.shape)
        object_id, check = object_ids[i], check_ahead[i]
        baba_i, a_ba_i, qc_i, k_a_i, k_b_i = baba[i], a_ba[i], qc[i], k_a[i], k_b[i]
        for v in range(v0, v1):
            for u in range(u0, u1):
                d_ba = ba_rows[i, v] + ba_cols[i, u]
                nqb = w_rows[i, v] + w_cols[i, u]
                qa = dd[v, u] * baba_i - d_ba * d_ba
                root = np.sqrt(nqb * nqb - qa * qc_i)
                t = (nqb - root) / qa
                axial = t * d_ba - a_ba_i
                past_a = axial > zero
                if not (past_a and axial < baba_i):
                    d_a = a_rows[i, v] + a_cols[i, u]
                    dc = d_a + d_ba if past_a else d_a
                    disc = dc * dc - dd[v, u] * (k_b_i if past_a else k_a_i)
                    t = (dc - np.sqrt(disc)) * inv_dd[v, u]
                if t < depth[v, u] and (not check or t > near):
                    depth[v, u] = t
                    ids[v, u] = object_id


_DEPTH_SIG = types.void(
    _F32_2D, types.Array(types.boolean, 2, "C", readonly=True), _F32_2D,
    *(types.float32,) * 7, types.Array(types.uint16, 2, "C"),
)  # fmt: skip


@numba.njit(_DEPTH_SIG, cache=True, nogil=True, error_model="numpy")
def depth_readings(
    z, dropped, normals, jump, min_range, max_range, quad, const, scale, half, out
):  # pragma: no cover - compiled
    """Device millimetres of ideal depths z (metres): zero where dropped, out of range or on
    the farther side of a jump to a 4-neighbour; else z scale + (quad z^2 + const) normal,
    rounded. `quad`, `const` carry the frame's noise sign and the mm scale; see
    `render.DepthSensor.measure`, which this repeats pixel by pixel."""
    height, width = z.shape
    zero, top = np.float32(0.0), np.float32(65535.0)
    for v in range(height):
        for u in range(width):
            here = z[v, u]
            invalid = dropped[v, u] or here < min_range or here > max_range
            invalid = invalid or (u > 0 and here - z[v, u - 1] > jump)
            invalid = invalid or (u + 1 < width and z[v, u + 1] - here < -jump)
            invalid = invalid or (v > 0 and here - z[v - 1, u] > jump)
            invalid = invalid or (v + 1 < height and z[v + 1, u] - here < -jump)
            if invalid:
                out[v, u] = 0
                continue
            work = here * quad * here + const
            work = work * normals[v, u] + here * scale + half
            out[v, u] = np.uint16(min(max(work, zero), top))


# -- screen-space bounds (the formulas of `render._axis_extent` and its callers) -------------


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _extent(lateral, depth, radius, focal, centre, size):  # pragma: no cover - compiled
    """[start, stop) along one image axis of a sphere ahead: `render._axis_extent`."""
    rho = np.hypot(lateral, depth)
    half = np.arcsin(min(max(radius / max(rho, 1e-12), 0.0), 1.0))
    angle = np.arctan2(lateral, depth)
    low = focal * np.tan(min(max(angle - half, -1.5), 1.5)) + centre
    high = focal * np.tan(min(max(angle + half, -1.5), 1.5)) + centre
    start = min(max(np.floor(low) - 1.0, 0.0), np.float64(size))
    stop = min(max(np.floor(high) + 2.0, 0.0), np.float64(size))
    return np.intp(start), np.intp(stop)


@numba.njit(cache=True, nogil=True)
def _whole_image(out, grid):  # pragma: no cover - compiled
    """The rectangle (4,) of the whole image (rows, then columns)."""
    out[0], out[1], out[2], out[3] = 0, np.intp(grid[5]), 0, np.intp(grid[2])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sphere_rect(x, y, z, radius, grid, near, out):  # pragma: no cover - compiled
    """One sphere's rectangle into `out` (4,); whether it lies wholly ahead."""
    fx, cx, width, fy, cy, height = grid
    ahead = z - radius > near
    safe_z = z if ahead else 1.0
    out[2], out[3] = _extent(x, safe_z, radius, fx, cx, width)
    out[0], out[1] = _extent(y, safe_z, radius, fy, cy, height)
    if not ahead:
        _whole_image(out, grid)
    if z + radius <= near:
        out[:] = 0
    return ahead


_GRID = types.UniTuple(types.float64, 6)
_F64_2D = types.Array(types.float64, 2, "C", readonly=True)
_F64_1D = types.Array(types.float64, 1, "C", readonly=True)
_RECTS_OUT = types.Array(types.intp, 2, "C")
_AHEAD_OUT = types.Array(types.boolean, 1, "C")


@numba.njit(
    types.void(_F64_2D, _F64_1D, _GRID, types.float64, _RECTS_OUT, _AHEAD_OUT),
    cache=True, nogil=True, error_model="numpy",
)  # fmt: skip
def sphere_rects(centres, radii, grid, near, rects, ahead):  # pragma: no cover - compiled
    """`render._sphere_rects` for camera-frame spheres; grid = (fx, cx, width, fy, cy,
    height)."""
    for i in range(centres.shape[0]):
        x, y, z = centres[i, 0], centres[i, 1], centres[i, 2]
        ahead[i] = _sphere_rect(x, y, z, radii[i], grid, near, rects[i])


@numba.njit(
    types.void(_F64_2D, _F64_2D, _F64_1D, _GRID, types.float64, _RECTS_OUT, _AHEAD_OUT),
    cache=True, nogil=True, error_model="numpy",
)  # fmt: skip
def capsule_rects(a, b, radii, grid, near, rects, ahead):  # pragma: no cover - compiled
    """`render._capsule_rects`: the hull of the end spheres' rectangles."""
    end = np.empty(4, np.intp)
    for i in range(a.shape[0]):
        ahead_a = _sphere_rect(a[i, 0], a[i, 1], a[i, 2], radii[i], grid, near, rects[i])
        ahead_b = _sphere_rect(b[i, 0], b[i, 1], b[i, 2], radii[i], grid, near, end)
        rects[i, 0], rects[i, 1] = min(rects[i, 0], end[0]), max(rects[i, 1], end[1])
        rects[i, 2], rects[i, 3] = min(rects[i, 2], end[2]), max(rects[i, 3], end[3])
        ahead[i] = ahead_a and ahead_b
        if not ahead[i]:  # one end ahead, the other not: the projection is unbounded
            _whole_image(rects[i], grid)
        if a[i, 2] + radii[i] <= near and b[i, 2] + radii[i] <= near:
            rects[i, :] = 0
