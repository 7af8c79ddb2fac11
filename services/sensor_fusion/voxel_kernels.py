"""Compiled loops of `segmentation.voxel_downsample`: voxel indices and voxel means.

`voxel_cells` is floor(p / voxel) per coordinate, in one pass that also finds the index
range (and flags a point whose index is not finite or beyond +-limit). `dense_voxel_means`
(a compact cloud: a dense (i, j, k) grid) and `sparse_voxel_means` (a spread one: a hash of
the voxel keys) sum the points of each voxel in input order and divide by the count, as
`np.bincount` with weights and a stable sort with `np.add.reduceat` do, so the means are
bit-identical to the NumPy formulation they replace (`tests/unit/test_segmentation.py`
holds them to it); the voxels come out in (i, j, k) order.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types

_POINTS = [types.Array(dtype, 2, "C", readonly=True) for dtype in (types.float32, types.float64)]
_CELLS = types.Array(types.int64, 2, "C")
_CELLS_IN = types.Array(types.int64, 2, "C", readonly=True)
_RANGE = types.Array(types.int64, 1, "C")
_RANGE_IN = types.Array(types.int64, 1, "C", readonly=True)


@numba.njit(
    [types.boolean(p, types.float64, types.float64, _CELLS, _RANGE, _RANGE) for p in _POINTS],
    cache=True,
    nogil=True,
    error_model="numpy",
)
def voxel_cells(points, voxel_m, limit, cells, low, high):  # pragma: no cover - compiled
    """cells[:, n] = floor(points[n] / voxel_m) with their per-axis low and high; False if
    an index is not finite or not within +-limit (cells are then incomplete)."""
    low[:] = np.iinfo(np.int64).max
    high[:] = np.iinfo(np.int64).min
    for n in range(points.shape[0]):
        for axis in range(3):
            index = np.floor(np.float64(points[n, axis]) / voxel_m)
            if not abs(index) < limit:
                return False
            cell = np.int64(index)
            cells[axis, n] = cell
            low[axis] = min(low[axis], cell)
            high[axis] = max(high[axis], cell)
    return True


@numba.njit(
    [types.float32[:, ::1](p, _CELLS_IN, _RANGE_IN, _RANGE_IN) for p in _POINTS],
    cache=True,
    nogil=True,
    error_model="numpy",
)
def dense_voxel_means(points, cells, low, extent):  # pragma: no cover - compiled
    """Mean point of every occupied voxel of the grid `low` + [0, extent), float32 (M, 3)."""
    size = extent[0] * extent[1] * extent[2]
    n_points = points.shape[0]
    # Per grid voxel its count, then its slot among the occupied ones: 4 bytes per voxel
    # of the grid, where three float64 sums per voxel would cost eight times as much.
    slot = np.zeros(size, np.int32)
    voxel = np.empty(n_points, np.int64)
    for n in range(n_points):
        i = cells[0, n] - low[0]
        j = cells[1, n] - low[1]
        k = cells[2, n] - low[2]
        voxel[n] = (i * extent[1] + j) * extent[2] + k
        slot[voxel[n]] += 1
    counts = np.empty(n_points, np.int64)
    occupied = 0
    for b in range(size):
        if slot[b] > 0:
            counts[occupied] = slot[b]
            slot[b] = occupied
            occupied += 1
    # Each voxel's sums in input order: bincount's order of additions.
    sums = np.zeros((occupied, 3), np.float64)
    for n in range(n_points):
        m = slot[voxel[n]]
        for axis in range(3):
            sums[m, axis] += np.float64(points[n, axis])
    out = np.empty((occupied, 3), np.float32)
    for m in range(occupied):
        for axis in range(3):
            out[m, axis] = np.float32(sums[m, axis] / np.float64(counts[m]))
    return out


_EMPTY = np.int64(-1)
_FIBONACCI = np.uint64(0x9E3779B97F4A7C15)  # 2**64 / golden ratio: spreads packed keys


@numba.njit(
    [types.float32[:, ::1](p, _CELLS_IN, types.int64, types.int64) for p in _POINTS],
    cache=True,
    nogil=True,
    error_model="numpy",
)
def sparse_voxel_means(points, cells, key_bits, key_half):  # pragma: no cover - compiled
    """Mean point of every occupied voxel, float32 (M, 3) in (i, j, k) order, for clouds
    whose voxels are too spread for a dense grid: voxels are found by an open-addressing hash
    of their packed key (as `segmentation.voxel_keys` packs it), then sorted by key."""
    n_points = points.shape[0]
    bits = 1
    while (1 << bits) < 2 * n_points:
        bits += 1
    mask = (1 << bits) - 1
    shift = np.uint64(64 - bits)
    table_keys = np.full(1 << bits, _EMPTY, np.int64)
    table_slots = np.empty(1 << bits, np.int64)
    keys = np.empty(n_points, np.int64)
    counts = np.zeros(n_points, np.int64)
    sums = np.zeros((n_points, 3), np.float64)
    occupied = 0
    for n in range(n_points):
        key = (
            ((cells[0, n] + key_half) << (2 * key_bits))
            | ((cells[1, n] + key_half) << key_bits)
            | (cells[2, n] + key_half)
        )
        h = np.int64((np.uint64(key) * _FIBONACCI) >> shift)
        while table_keys[h] != _EMPTY and table_keys[h] != key:
            h = (h + 1) & mask
        if table_keys[h] == _EMPTY:
            table_keys[h] = key
            table_slots[h] = occupied
            keys[occupied] = key
            occupied += 1
        m = table_slots[h]
        counts[m] += 1
        # Each voxel's sums in input order: the order a stable sort and reduceat add in.
        for axis in range(3):
            sums[m, axis] += np.float64(points[n, axis])
    order = np.argsort(keys[:occupied])
    out = np.empty((occupied, 3), np.float32)
    for r in range(occupied):
        m = order[r]
        for axis in range(3):
            out[r, axis] = np.float32(sums[m, axis] / np.float64(counts[m]))
    return out
