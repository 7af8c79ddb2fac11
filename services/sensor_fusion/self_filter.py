"""Robot self-filter: drop the points that lie inside the robot's (inflated) link spheres.

Consumes a point cloud in the cell frame (float32 (P, 3)), the robot's link spheres in the same
frame (`common.messages.RobotState.link_spheres`, (N, 4): x, y, z, radius) and a padding in
metres. Produces a boolean keep mask (P,): True for a point that is *not* the robot's.

A point belongs to the robot when it lies in the closed ball of any sphere inflated by the
padding: ``|p - c_i| <= r_i + padding`` for some i. Points with NaN coordinates are never the
robot's (they are kept, so a later stage can count and reject them explicitly).

For large clouds the spheres are rasterised once per call into a coarse grid over the union
bounding box of the inflated spheres. Each cell is classified from the signed distance of its
centre to the union of balls: certainly inside, certainly outside, or straddling a sphere
surface. Only points in straddling cells get the exact per-sphere test, so the cost per point is
a handful of vector operations whatever the number of spheres.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.floating]
BoolArray = npt.NDArray[np.bool_]

_OUTSIDE = np.uint8(0)
_BOUNDARY = np.uint8(1)
_INSIDE = np.uint8(2)

# Below this many points building the grid costs more than testing every point exactly.
_GRID_MIN_POINTS = 20_000
# Cells per inflated radius of the smallest sphere: finer grids mean fewer exact tests but a
# costlier rasterisation; 4 balances the two for ~30 spheres and 10^5-10^6 points.
_CELLS_PER_RADIUS = 4.0
# Upper bound on the grid size so a far-away or huge sphere cannot exhaust memory.
_MAX_GRID_CELLS = 1 << 21
# Exact tests are done in chunks so the (chunk, N) distance matrix stays in cache-friendly sizes.
_EXACT_CHUNK = 8_192
# Row block of the vectorised cell lookup (see _SphereGrid.lookup).
_BLOCK = 512


def remove_robot_points(
    points: FloatArray,
    spheres: FloatArray,
    padding_m: float,
) -> BoolArray:
    """Return the keep mask (P,) of `points`: False where a point is inside an inflated sphere."""
    pts = _as_points(points)
    balls = _inflated_spheres(spheres, padding_m)
    if pts.shape[0] == 0 or balls.shape[0] == 0:
        return np.ones(pts.shape[0], dtype=bool)
    if pts.shape[0] < _GRID_MIN_POINTS:
        return ~_inside_exact(pts, balls)
    return ~_inside_with_grid(pts, balls)


def _as_points(points: FloatArray) -> np.ndarray:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {pts.shape}")
    return pts


def _inflated_spheres(spheres: FloatArray, padding_m: float) -> np.ndarray:
    """Spheres as float64 (N, 4) with the padding added to the radius."""
    if not np.isfinite(padding_m) or padding_m < 0.0:
        raise ValueError(f"padding_m must be finite and >= 0, got {padding_m}")
    balls = np.array(spheres, dtype=np.float64, copy=True).reshape(-1, 4)
    if not np.isfinite(balls).all():
        raise ValueError("spheres must be finite")
    if (balls[:, 3] < 0.0).any():
        raise ValueError("sphere radii must be >= 0")
    balls[:, 3] += padding_m
    return balls


def _inside_exact(points: np.ndarray, balls: np.ndarray) -> BoolArray:
    """Exact membership test of every point against every ball (float64, chunked)."""
    out = np.empty(points.shape[0], dtype=bool)
    for start in range(0, points.shape[0], _EXACT_CHUNK):
        chunk = points[start : start + _EXACT_CHUNK]
        out[start : start + chunk.shape[0]] = _inside_exact_chunk(chunk, balls)
    return out


def _inside_exact_chunk(points: np.ndarray, balls: np.ndarray) -> BoolArray:
    # |p - c|^2 <= r^2  <=>  |p|^2 - 2 p.c + (|c|^2 - r^2) <= 0; the p.c term is one matrix
    # product for all spheres. float64 keeps the cancellation error far below a micrometre.
    p = points.astype(np.float64)
    centres = balls[:, :3]
    offset = np.einsum("ij,ij->i", centres, centres) - balls[:, 3] ** 2
    # NaN rows compare False everywhere, hence are never inside; their warnings are noise.
    with np.errstate(invalid="ignore"):
        d2 = p @ (-2.0 * centres.T)
        d2 += offset
        d2 += np.einsum("ij,ij->i", p, p)[:, None]
        return (d2 <= 0.0).any(axis=1)


class _SphereGrid:
    """Cell classification (outside / boundary / inside) of the union of balls."""

    def __init__(self, balls: np.ndarray) -> None:
        radii = balls[:, 3]
        lo = (balls[:, :3] - radii[:, None]).min(axis=0)
        hi = (balls[:, :3] + radii[:, None]).max(axis=0)
        self.cell = _cell_size(lo, hi, float(radii.max()), float(radii.min()))
        # Two empty border cells on every side: out-of-grid points are clamped onto the outer
        # one, whose centre is 1.5 cells from every ball, hence classified outside.
        self.origin = lo - 2.0 * self.cell
        self.dims = np.ceil((hi - lo) / self.cell).astype(np.int64) + 4
        self.status = _classify_cells(balls, self.origin, self.cell, self.dims)

    def lookup(self, points: np.ndarray) -> np.ndarray:
        """Status of the cell of every point (out-of-grid and NaN points map to a border cell)."""
        n = points.shape[0]
        # Per-axis operations on an (n, 3) array run an inner loop of length 3, which is ~10x
        # slower than a scalar operation; viewing the rows in blocks of _BLOCK makes the inner
        # loop 3 * _BLOCK long. The padding rows are zeros and dropped at the end.
        rows = -(-n // _BLOCK) * _BLOCK
        f = np.empty((rows, 3), dtype=np.float32)
        np.multiply(points, np.float32(1.0 / self.cell), out=f[:n], casting="unsafe")
        f[n:] = 0.0
        blocks = f.reshape(-1, 3 * _BLOCK)
        blocks -= np.tile((self.origin / self.cell).astype(np.float32), _BLOCK)
        # fmax/fmin (not maximum/minimum) so NaN becomes 0, i.e. lands on an empty border cell.
        np.fmax(blocks, np.float32(0.0), out=blocks)
        np.fmin(blocks, np.tile((self.dims - 1).astype(np.float32), _BLOCK), out=blocks)
        np.floor(blocks, out=blocks)
        # Integers below 2**24 are exact in float32, so the flat index is exact too.
        flat = f[:n, 0] * np.float32(self.dims[1] * self.dims[2])
        flat += f[:n, 1] * np.float32(self.dims[2])
        flat += f[:n, 2]
        return self.status.take(flat.astype(np.intp))


def _cell_size(lo: np.ndarray, hi: np.ndarray, r_max: float, r_min: float) -> float:
    extent = np.maximum(hi - lo, 1e-6)
    # A point sphere (radius 0) must not drive the cell size to zero.
    reference = r_min if r_min > 1e-3 else max(r_max, 1e-3)
    cell = reference / _CELLS_PER_RADIUS
    min_cell = float(np.cbrt(np.prod(extent + 2.0 * reference) / _MAX_GRID_CELLS))
    return max(cell, min_cell)


def _classify_cells(
    balls: np.ndarray, origin: np.ndarray, cell: float, dims: np.ndarray
) -> npt.NDArray[np.uint8]:
    """Flat uint8 grid of cell states from the signed distance of cell centres to the balls."""
    sdist = np.full(tuple(dims), np.inf, dtype=np.float32)
    # A point of a cell is at most `half_diag` from its centre; the margin absorbs the float32
    # rounding of the points' cell coordinates so that the classification stays conservative.
    half_diag = 0.5 * np.sqrt(3.0) * cell * (1.0 + 1e-3) + 1e-6
    for x, y, z, r in balls:
        _splat_sphere(sdist, np.array([x, y, z]), r, origin, cell, r + half_diag + cell)
    status = np.full(sdist.shape, _BOUNDARY, dtype=np.uint8)
    status[sdist <= -half_diag] = _INSIDE
    status[sdist > half_diag] = _OUTSIDE
    return status.reshape(-1)


def _splat_sphere(
    sdist: np.ndarray,
    centre: np.ndarray,
    radius: float,
    origin: np.ndarray,
    cell: float,
    reach: float,
) -> None:
    """Lower `sdist` to this sphere's signed distance within its reach box (a grid sub-view)."""
    first = np.maximum(np.floor((centre - reach - origin) / cell).astype(np.int64), 0)
    last = np.minimum(np.ceil((centre + reach - origin) / cell).astype(np.int64), sdist.shape)
    axes = [
        (origin[k] + (np.arange(first[k], last[k]) + 0.5) * cell - centre[k]) ** 2 for k in range(3)
    ]
    d2 = axes[0][:, None, None] + axes[1][None, :, None] + axes[2][None, None, :]
    view = sdist[first[0] : last[0], first[1] : last[1], first[2] : last[2]]
    np.minimum(view, np.sqrt(d2) - radius, out=view, casting="unsafe")


def _inside_with_grid(points: np.ndarray, balls: np.ndarray) -> BoolArray:
    grid = _SphereGrid(balls)
    status = grid.lookup(points)
    inside = status == _INSIDE
    unsure = np.flatnonzero(status == _BOUNDARY)
    if unsure.size:
        inside[unsure] = _inside_exact(points[unsure], balls)
    return inside
