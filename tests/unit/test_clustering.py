"""Tests of services.sensor_fusion.clustering: connected-voxel semantics and the id tracker."""

from __future__ import annotations

from collections.abc import Iterator
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import pdist, squareform

from services.sensor_fusion import clustering
from services.sensor_fusion.clustering import ClusterTracker, euclidean_clusters

# Pairs whose distance is this close to a bound may fall either side through float rounding.
SLACK_M = 1e-6


@pytest.fixture(params=["dense", "sorted"])
def grid_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """Run a test through both voxel-graph implementations."""
    if request.param == "sorted":
        monkeypatch.setattr(clustering, "_DENSE_MAX_CELLS", 0)
    yield request.param


# _DENSE_MAX_CELLS values selecting each voxel-graph implementation (for hypothesis tests, which
# cannot use function-scoped fixtures).
BOTH_PATHS = pytest.mark.parametrize(
    "dense_max", [clustering._DENSE_MAX_CELLS, 0], ids=["dense", "sorted"]
)


def single_linkage(points: np.ndarray, distance: float) -> np.ndarray:
    """Brute-force single-linkage components: an edge between points closer than `distance`."""
    adjacency = squareform(pdist(points.astype(np.float64))) < distance
    return connected_components(adjacency, directed=False)[1]


def voxel_reference(points: np.ndarray, tol: float) -> np.ndarray:
    """Brute-force connected voxels: voxels joined when their indices differ by <= 1 per axis."""
    q = np.floor(points.astype(np.float64) / tol).astype(np.int64)
    chebyshev = np.abs(q[:, None, :] - q[None, :, :]).max(axis=2)
    return connected_components(chebyshev <= 1, directed=False)[1]


def refines(fine: np.ndarray, coarse: np.ndarray) -> bool:
    """True when every class of `fine` lies inside one class of `coarse`."""
    pairs = set(zip(fine.tolist(), coarse.tolist(), strict=True))
    return len(pairs) == len(set(fine.tolist()))


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    return refines(a, b) and refines(b, a)


def random_cloud(seed: int, n: int, extent: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-extent, extent, (n, 3)).astype(np.float32)


@BOTH_PATHS
@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 250), tol=st.floats(0.05, 0.3))
def test_matches_connected_voxel_reference(dense_max: int, seed: int, n: int, tol: float) -> None:
    points = random_cloud(seed, n, 0.8)
    with mock.patch.object(clustering, "_DENSE_MAX_CELLS", dense_max):
        labels = euclidean_clusters(points, tol, min_points=1)
    assert labels.dtype == np.int32 and labels.shape == (n,)
    assert (labels >= 0).all()
    assert same_partition(labels, voxel_reference(points, tol))


@BOTH_PATHS
@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 250), tol=st.floats(0.05, 0.3))
def test_between_single_linkage_at_tol_and_2sqrt3_tol(
    dense_max: int, seed: int, n: int, tol: float
) -> None:
    points = random_cloud(seed, n, 0.8)
    with mock.patch.object(clustering, "_DENSE_MAX_CELLS", dense_max):
        labels = euclidean_clusters(points, tol, min_points=1)
    # Points closer than the tolerance always share a cluster...
    assert refines(single_linkage(points, tol - SLACK_M), labels)
    # ...and a cluster never spans two single-linkage components at 2 * sqrt(3) * tol.
    assert refines(labels, single_linkage(points, 2.0 * np.sqrt(3.0) * tol + SLACK_M))


def test_close_pairs_share_a_label_across_voxel_faces() -> None:
    # A pair straddling a voxel corner, closer than the tolerance: indices differ on all axes.
    tol = 0.1
    points = np.array([[0.099, 0.099, 0.099], [0.101, 0.101, 0.101]], dtype=np.float32)
    labels = euclidean_clusters(points, tol, min_points=1)
    assert labels[0] == labels[1] == 0


def test_two_separated_blobs_give_two_clusters(grid_path: str) -> None:
    rng = np.random.default_rng(0)
    a = rng.normal([0.0, 0.0, 1.0], 0.05, (500, 3))
    b = rng.normal([1.0, 0.5, 1.0], 0.05, (300, 3))
    points = np.vstack([a, b]).astype(np.float32)
    labels = euclidean_clusters(points, 0.05, min_points=20)
    # Labels are ordered by decreasing size.
    assert set(labels[:500]) == {0}
    assert set(labels[500:]) == {1}


def test_small_clusters_are_dropped(grid_path: str) -> None:
    rng = np.random.default_rng(1)
    big = rng.normal([0.0, 0.0, 0.0], 0.05, (400, 3))
    medium = rng.normal([2.0, 0.0, 0.0], 0.03, (60, 3))
    speck = rng.normal([0.0, 2.0, 0.0], 0.005, (5, 3))
    points = np.vstack([big, speck, medium]).astype(np.float32)
    labels = euclidean_clusters(points, 0.05, min_points=50)
    assert set(labels[:400]) == {0}
    assert set(labels[400:405]) == {-1}
    assert set(labels[405:]) == {1}


def test_min_points_counts_points_not_voxels() -> None:
    # 30 points in one voxel form a cluster of 30 points.
    points = np.full((30, 3), 0.5, dtype=np.float32)
    assert (euclidean_clusters(points, 0.1, min_points=30) == 0).all()
    assert (euclidean_clusters(points, 0.1, min_points=31) == -1).all()


def test_empty_and_non_finite_points() -> None:
    assert euclidean_clusters(np.empty((0, 3), np.float32), 0.05, 1).shape == (0,)
    points = np.zeros((6, 3), np.float32)
    points[1] = np.nan
    points[4] = [0.0, np.inf, 0.0]
    labels = euclidean_clusters(points, 0.05, min_points=1)
    np.testing.assert_array_equal(labels, [0, -1, 0, 0, -1, 0])
    all_bad = np.full((3, 3), np.nan, np.float32)
    assert (euclidean_clusters(all_bad, 0.05, 1) == -1).all()


def test_negative_coordinates_and_large_extent(grid_path: str) -> None:
    rng = np.random.default_rng(2)
    points = np.vstack(
        [rng.normal(-50.0, 0.02, (100, 3)), rng.normal(50.0, 0.02, (100, 3))]
    ).astype(np.float32)
    labels = euclidean_clusters(points, 0.05, min_points=1)
    assert labels.max() == 1
    assert len(set(labels[:100])) == 1 and len(set(labels[100:])) == 1


def test_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError):
        euclidean_clusters(np.zeros((3, 3), np.float32), 0.0, 1)
    with pytest.raises(ValueError):
        euclidean_clusters(np.zeros((3, 2), np.float32), 0.05, 1)


# --- ClusterTracker ---------------------------------------------------------------------------


def blob(rng: np.random.Generator, centre, n: int = 300, spread: float = 0.05) -> np.ndarray:
    return rng.normal(centre, spread, (n, 3)).astype(np.float32)


def frame(*blobs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    points = np.vstack(blobs) if blobs else np.empty((0, 3), np.float32)
    return points, euclidean_clusters(points, 0.05, min_points=20)


def ids_by_blob(ids: np.ndarray, labels: np.ndarray, sizes: list[int]) -> list[int]:
    """The tracker id of each blob of a frame built by `frame` (blobs in order, given sizes)."""
    starts = np.cumsum([0, *sizes[:-1]])
    return [int(ids[labels[s]]) for s in starts]


def test_tracker_keeps_the_id_of_a_moving_blob() -> None:
    rng = np.random.default_rng(3)
    tracker = ClusterTracker(voxel_m=0.05, gate_m=0.3)
    seen = set()
    for step in range(30):
        points, labels = frame(blob(rng, [0.02 * step, 0.0, 1.0]))
        ids = tracker.update(points, labels)
        assert ids.shape == (1,)
        seen.add(int(ids[0]))
    assert seen == {0}


def test_tracker_gives_a_new_blob_a_new_id() -> None:
    rng = np.random.default_rng(4)
    tracker = ClusterTracker()
    points, labels = frame(blob(rng, [0.0, 0.0, 1.0]))
    (first,) = tracker.update(points, labels)
    points, labels = frame(blob(rng, [0.0, 0.0, 1.0]), blob(rng, [2.0, 0.0, 1.0], n=200))
    ids = tracker.update(points, labels)
    old, new = ids_by_blob(ids, labels, [300, 200])
    assert old == first
    assert new != first


def test_tracker_ids_follow_blobs_not_label_order() -> None:
    # The blobs swap their size order (hence labels) while moving; ids must stay with the blobs.
    rng = np.random.default_rng(5)
    tracker = ClusterTracker(gate_m=0.3)
    history: list[list[int]] = []
    for step in range(10):
        n_a, n_b = (400, 200) if step < 5 else (200, 400)
        points, labels = frame(
            blob(rng, [0.03 * step, 0.0, 1.0], n_a), blob(rng, [1.5, 0.03 * step, 1.0], n_b)
        )
        history.append(ids_by_blob(tracker.update(points, labels), labels, [n_a, n_b]))
    assert all(h == history[0] for h in history)
    assert history[0][0] != history[0][1]


def test_tracker_survives_a_blob_vanishing_briefly() -> None:
    rng = np.random.default_rng(6)
    tracker = ClusterTracker(max_missed=3)
    (first,) = tracker.update(*frame(blob(rng, [0.0, 0.0, 1.0])))
    for _ in range(3):
        ids = tracker.update(*frame())
        assert ids.shape == (0,)
    assert tracker.live_ids == [first]
    (again,) = tracker.update(*frame(blob(rng, [0.05, 0.0, 1.0])))
    assert again == first


def test_tracker_retires_a_blob_gone_too_long() -> None:
    rng = np.random.default_rng(7)
    tracker = ClusterTracker(max_missed=2)
    (first,) = tracker.update(*frame(blob(rng, [0.0, 0.0, 1.0])))
    other = blob(rng, [3.0, 0.0, 1.0])
    for _ in range(3):
        tracker.update(*frame(other))
    assert first not in tracker.live_ids
    points, labels = frame(other, blob(rng, [0.0, 0.0, 1.0]))
    returned = ids_by_blob(tracker.update(points, labels), labels, [300, 300])[1]
    assert returned not in (first, tracker.live_ids[0])


def test_tracker_ignores_noise_labels() -> None:
    rng = np.random.default_rng(8)
    tracker = ClusterTracker()
    points = blob(rng, [0.0, 0.0, 1.0])
    labels = np.full(points.shape[0], -1, dtype=np.int32)
    assert tracker.update(points, labels).shape == (0,)
    assert tracker.live_ids == []
