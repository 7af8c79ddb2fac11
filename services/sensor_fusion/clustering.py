"""Euclidean clustering of the foreground points (connected voxels) and stable cluster ids.

Consumes the merged, downsampled foreground points of the depth cameras in the cell frame
(float32 (P, 3)). Produces a label per point (int32 (P,), -1 for noise or too small a cluster)
and, through `ClusterTracker`, an id per cluster that stays the same from frame to frame.

Semantics of `euclidean_clusters` (the "connected voxels" equivalent of a Euclidean tolerance):
the cell frame is cut into cubic voxels of edge ``tolerance_m`` aligned on the origin
(voxel index ``floor(p / tolerance_m)``); two points are in the same cluster exactly when their
voxels are joined by a chain of occupied voxels, each 26-adjacent to the next (they differ by at
most one on every axis). Consequences, with t = tolerance_m:

* two points closer than t (|p - q| < t) always share a cluster: every coordinate differs by
  less than t, so their voxel indices differ by at most one on every axis;
* two points of 26-adjacent voxels are less than 2 * sqrt(3) * t apart, so a cluster never
  joins points that single-linkage at 2 * sqrt(3) * t would keep apart.

So the partition is coarser than (or equal to) single-linkage clustering at t and finer than
(or equal to) single-linkage at 2 * sqrt(3) * t (p / t is computed in float64, so only pairs
within rounding of a bound can differ). `min_points` counts points, not voxels. Points with a
non-finite coordinate get -1. Labels are 0..K-1 in decreasing order of cluster size.

The voxel graph is built from a dense voxel-id grid over the points' bounding box when that box
is small enough, else from sorted voxel keys; its components come from scipy's csgraph.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

FloatArray = npt.NDArray[np.floating]
IntArray = npt.NDArray[np.integer]

NOISE = -1

# Half of the 26-neighbourhood: each adjacency is looked up once, from its lower voxel.
_HALF_NEIGHBOURS = np.array(
    [
        (i, j, k)
        for i in (-1, 0, 1)
        for j in (-1, 0, 1)
        for k in (-1, 0, 1)
        if (i, j, k) > (0, 0, 0)
    ],
    dtype=np.int64,
)
# Largest bounding box (in voxels) for which a dense voxel-index grid is used; beyond it the
# voxels are found by sorting and binary search, which does not depend on the extent.
_DENSE_MAX_CELLS = 1 << 23


def euclidean_clusters(points: FloatArray, tolerance_m: float, min_points: int) -> IntArray:
    """Label every point with its connected-voxel cluster (see the module docstring).

    Clusters with fewer than `min_points` points are labelled -1, as are non-finite points.
    """
    if not np.isfinite(tolerance_m) or tolerance_m <= 0.0:
        raise ValueError(f"tolerance_m must be finite and > 0, got {tolerance_m}")
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {pts.shape}")
    labels = np.full(pts.shape[0], NOISE, dtype=np.int32)
    if pts.shape[0] == 0:
        return labels
    # The whole-array check is ~30x cheaper than the per-row one, and almost always passes.
    if np.isfinite(pts).all():
        labels[:] = _cluster_finite(pts, tolerance_m, min_points)
        return labels
    finite = np.isfinite(pts).all(axis=1)
    if finite.any():
        labels[finite] = _cluster_finite(pts[finite], tolerance_m, min_points)
    return labels


def voxel_indices(points: FloatArray, voxel_m: float) -> npt.NDArray[np.int64]:
    """Integer voxel coordinates (P, 3) of finite points: floor(p / voxel_m)."""
    return np.floor(np.asarray(points, dtype=np.float64) / voxel_m).astype(np.int64)


def _cluster_finite(points: np.ndarray, tolerance_m: float, min_points: int) -> np.ndarray:
    # Axis-major (3, P) layout: every per-axis step below is then a contiguous 1-D operation,
    # several times faster than the same step on the columns of a (P, 3) array.
    q = np.floor(np.ascontiguousarray(points.T, dtype=np.float64) / tolerance_m)
    # One empty voxel of margin on every side so that no neighbour offset wraps around an axis
    # of the linearised index.
    q -= q.min(axis=1, keepdims=True) - 1.0
    dims = q.max(axis=1).astype(np.int64) + 2
    n_cells = int(np.prod(dims))
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    flat = (q[0] * float(strides[0]) + q[1] * float(strides[1]) + q[2]).astype(np.int64)
    if n_cells <= _DENSE_MAX_CELLS:
        voxel_of_point, neighbours = _voxel_graph_dense(flat, n_cells, strides)
    else:
        voxel_of_point, neighbours = _voxel_graph_sorted(flat, strides)
    voxel_label = _components(neighbours)
    return _rank_and_filter(voxel_label[voxel_of_point], min_points)


def _voxel_graph_dense(
    flat: np.ndarray, n_cells: int, strides: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Voxel id of every point and the (V, 13) neighbour voxel ids (-1: empty) via a dense grid.

    Voxel ids follow the linear cell index, so every row of the neighbour table is increasing
    (the offsets are sorted too). The grid holds voxel id + 1 (0 = empty); np.zeros is lazily
    mapped, so only the pages the occupied voxels fall in are touched.
    """
    n = flat.shape[0]
    grid = np.zeros(n_cells, dtype=np.int32)
    # Last writer wins: a cell then holds one representative point of its voxel.
    index = np.arange(1, n + 1, dtype=np.int32)
    grid[flat] = index
    cells = np.sort(flat[grid[flat] == index])
    grid[cells] = np.arange(1, cells.shape[0] + 1, dtype=np.int32)
    voxel_of_point = grid[flat] - 1
    neighbours = grid[cells[:, None] + (_HALF_NEIGHBOURS @ strides)[None, :]] - 1
    return voxel_of_point, neighbours


def _voxel_graph_sorted(flat: np.ndarray, strides: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Same result as `_voxel_graph_dense` from sorted unique voxel keys (any extent)."""
    cells, voxel_of_point = np.unique(flat, return_inverse=True)
    wanted = cells[:, None] + (_HALF_NEIGHBOURS @ strides)[None, :]
    pos = np.minimum(np.searchsorted(cells, wanted), cells.shape[0] - 1)
    neighbours = np.where(cells[pos] == wanted, pos, -1)
    return voxel_of_point.reshape(-1), neighbours


def _components(neighbours: np.ndarray) -> np.ndarray:
    """Connected component of every voxel from its (V, 13) half-neighbourhood table."""
    n_voxels = neighbours.shape[0]
    present = neighbours >= 0
    # Row-major boolean indexing yields the edges grouped by source voxel and, the rows being
    # increasing, sorted within each row: a valid CSR graph as is.
    indptr = np.zeros(n_voxels + 1, dtype=np.int32)
    np.cumsum(np.count_nonzero(present, axis=1), out=indptr[1:])
    indices = neighbours[present].astype(np.int32)
    # float64 data: the type csgraph works in, so it does not convert.
    graph = csr_matrix((np.ones(indices.shape[0]), indices, indptr), shape=(n_voxels, n_voxels))
    graph.has_sorted_indices = True
    _, labels = connected_components(graph, directed=True, connection="weak")
    return labels


def _rank_and_filter(component: np.ndarray, min_points: int) -> np.ndarray:
    """Relabel components 0..K-1 by decreasing size; those below `min_points` become -1."""
    sizes = np.bincount(component)
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    rank[sizes < min_points] = NOISE
    return rank[component].astype(np.int32)


@dataclass
class _Track:
    id: int
    keys: np.ndarray  # sorted unique voxel keys of the last seen cluster
    centroid: np.ndarray
    missed: int = 0


class ClusterTracker:
    """Stable cluster ids over frames by voxel overlap, falling back to centroid distance.

    `update(points, labels)` takes the labels of `euclidean_clusters` and returns, for every
    cluster label k = 0..K-1, its stable id. Association is a Hungarian assignment between the
    live tracks and the new clusters: a pair with voxel IoU >= `min_iou` costs 1 - IoU; otherwise
    a pair whose centroids are within `gate_m` costs 1 + distance / gate_m (so any overlap match
    beats any distance match); other pairs are not allowed. Unmatched clusters get fresh ids
    (never reused); a track unseen for more than `max_missed` frames is retired.
    """

    _FORBIDDEN = 1e6

    def __init__(
        self,
        voxel_m: float = 0.05,
        gate_m: float = 0.5,
        min_iou: float = 0.1,
        max_missed: int = 5,
    ) -> None:
        if voxel_m <= 0.0 or gate_m <= 0.0:
            raise ValueError("voxel_m and gate_m must be > 0")
        self.voxel_m = voxel_m
        self.gate_m = gate_m
        self.min_iou = min_iou
        self.max_missed = max_missed
        self._tracks: list[_Track] = []
        self._next_id = 0

    @property
    def live_ids(self) -> list[int]:
        """Ids of the tracks still alive (seen within the last `max_missed` frames)."""
        return [t.id for t in self._tracks]

    def update(self, points: FloatArray, labels: IntArray) -> npt.NDArray[np.int64]:
        """Associate this frame's clusters with the tracks; return the id of every cluster."""
        pts = np.asarray(points)
        lab = np.asarray(labels)
        n_clusters = int(lab.max()) + 1 if lab.size else 0
        keys, centroids, present = self._describe(pts, lab, n_clusters)
        ids = np.full(n_clusters, -1, dtype=np.int64)
        n_old = len(self._tracks)
        matched_tracks = self._associate(keys, centroids, present, ids)
        for k in np.flatnonzero(present & (ids < 0)):
            ids[k] = self._new_track(keys[k], centroids[k])
        self._age(n_old, matched_tracks)
        return ids

    def _describe(
        self, points: np.ndarray, labels: np.ndarray, n_clusters: int
    ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """Sorted voxel keys, centroid and presence of every cluster label."""
        keys: list[np.ndarray] = []
        centroids = np.zeros((n_clusters, 3))
        present = np.zeros(n_clusters, dtype=bool)
        for k in range(n_clusters):
            member = points[labels == k]
            if member.shape[0] == 0:
                keys.append(np.empty(0, dtype=np.int64))
                continue
            keys.append(np.unique(_pack(voxel_indices(member, self.voxel_m))))
            centroids[k] = member.mean(axis=0, dtype=np.float64)
            present[k] = True
        return keys, centroids, present

    def _associate(
        self,
        keys: list[np.ndarray],
        centroids: np.ndarray,
        present: np.ndarray,
        ids: np.ndarray,
    ) -> set[int]:
        """Fill `ids` for the clusters matched to a track; return the matched track indices."""
        candidates = np.flatnonzero(present)
        if not self._tracks or candidates.size == 0:
            return set()
        cost = self._cost(keys, centroids, candidates)
        rows, cols = linear_sum_assignment(cost)
        matched: set[int] = set()
        for t, c in zip(rows, cols, strict=True):
            if cost[t, c] >= self._FORBIDDEN:
                continue
            k = candidates[c]
            track = self._tracks[t]
            track.keys, track.centroid, track.missed = keys[k], centroids[k], 0
            ids[k] = track.id
            matched.add(int(t))
        return matched

    def _cost(
        self, keys: list[np.ndarray], centroids: np.ndarray, candidates: np.ndarray
    ) -> np.ndarray:
        iou = np.array(
            [[_iou(t.keys, keys[k]) for k in candidates] for t in self._tracks], dtype=np.float64
        )
        track_centroids = np.array([t.centroid for t in self._tracks])
        dist = np.linalg.norm(track_centroids[:, None, :] - centroids[candidates][None], axis=2)
        cost = np.full(iou.shape, self._FORBIDDEN)
        by_distance = dist <= self.gate_m
        cost[by_distance] = 1.0 + dist[by_distance] / self.gate_m
        by_overlap = iou >= self.min_iou
        cost[by_overlap] = 1.0 - iou[by_overlap]
        return cost

    def _new_track(self, keys: np.ndarray, centroid: np.ndarray) -> int:
        track = _Track(id=self._next_id, keys=keys, centroid=centroid)
        self._next_id += 1
        self._tracks.append(track)
        return track.id

    def _age(self, n_old: int, matched: set[int]) -> None:
        """Count a missed frame on every unmatched old track and retire the stale ones."""
        survivors: list[_Track] = []
        for i, track in enumerate(self._tracks):
            # Tracks created in this frame (index >= n_old) were seen, hence not aged.
            if i < n_old and i not in matched:
                track.missed += 1
            if track.missed <= self.max_missed:
                survivors.append(track)
        self._tracks = survivors


def _pack(q: np.ndarray) -> np.ndarray:
    """One int64 key per voxel (21 bits per axis, offset so that negative indices fit)."""
    off = q + (1 << 20)
    return (off[:, 0] << 42) | (off[:, 1] << 21) | off[:, 2]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two sorted unique key arrays."""
    if a.size == 0 or b.size == 0:
        return 0.0
    inter = np.intersect1d(a, b, assume_unique=True).size
    return inter / (a.size + b.size - inter)
