"""Tests of services.sensor_fusion.self_filter against a brute-force float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.sensor_fusion import self_filter
from services.sensor_fusion.self_filter import remove_robot_points

# Points this close to an inflated sphere surface may be classified either way by float32
# coordinates; the reference ignores them.
SURFACE_SLACK_M = 1e-5


def reference_keep(
    points: np.ndarray, spheres: np.ndarray, padding: float
) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force keep mask and a mask of the points far enough from every surface to judge."""
    p = points.astype(np.float64)
    dist = np.linalg.norm(p[:, None, :] - spheres[None, :, :3], axis=2)
    margin = dist - (spheres[None, :, 3] + padding)
    keep = ~(margin <= 0.0).any(axis=1)
    judged = (np.abs(margin) > SURFACE_SLACK_M).all(axis=1)
    return keep, judged


def random_scene(seed: int, n_points: int, n_spheres: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-0.6, 0.6, (n_spheres, 3))
    radii = rng.uniform(0.0, 0.2, n_spheres)
    points = rng.uniform(-1.0, 1.0, (n_points, 3)).astype(np.float32)
    return points, np.c_[centres, radii]


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_points=st.integers(0, 3000),
    n_spheres=st.integers(1, 40),
    padding=st.floats(0.0, 0.1),
)
def test_matches_brute_force_small_clouds(
    seed: int, n_points: int, n_spheres: int, padding: float
) -> None:
    points, spheres = random_scene(seed, n_points, n_spheres)
    keep = remove_robot_points(points, spheres, padding)
    expected, judged = reference_keep(points, spheres, padding)
    assert keep.dtype == np.bool_ and keep.shape == (n_points,)
    np.testing.assert_array_equal(keep[judged], expected[judged])


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_spheres=st.integers(1, 40),
    padding=st.floats(0.0, 0.1),
)
def test_grid_path_matches_brute_force(seed: int, n_spheres: int, padding: float) -> None:
    # Large enough to take the rasterised-grid path.
    points, spheres = random_scene(seed, self_filter._GRID_MIN_POINTS + 5000, n_spheres)
    keep = remove_robot_points(points, spheres, padding)
    expected, judged = reference_keep(points, spheres, padding)
    np.testing.assert_array_equal(keep[judged], expected[judged])


def test_grid_path_points_near_surfaces() -> None:
    # Points concentrated in thin shells around the surfaces stress the boundary cells.
    rng = np.random.default_rng(7)
    spheres = np.c_[rng.uniform(-0.3, 0.3, (25, 3)), rng.uniform(0.03, 0.15, 25)]
    padding = 0.02
    which = rng.integers(0, 25, 60_000)
    direction = rng.normal(size=(60_000, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    shell = spheres[which, 3] + padding + rng.uniform(-0.01, 0.01, 60_000)
    points = (spheres[which, :3] + direction * shell[:, None]).astype(np.float32)
    keep = remove_robot_points(points, spheres, padding)
    expected, judged = reference_keep(points, spheres, padding)
    assert judged.mean() > 0.99
    np.testing.assert_array_equal(keep[judged], expected[judged])


@pytest.mark.parametrize("n_points", [100, self_filter._GRID_MIN_POINTS + 1])
def test_padding_inflates_the_radius(n_points: int) -> None:
    sphere = np.array([[1.0, 2.0, 3.0, 0.1]])
    offsets = np.zeros((n_points, 3), dtype=np.float32)
    offsets[:, 0] = np.linspace(0.0, 0.3, n_points)
    points = np.array([1.0, 2.0, 3.0], dtype=np.float32) + offsets
    keep = remove_robot_points(points, sphere, padding_m=0.05)
    dist = offsets[:, 0].astype(np.float64)
    assert not keep[dist < 0.15 - SURFACE_SLACK_M].any()
    assert keep[dist > 0.15 + SURFACE_SLACK_M].all()
    # Zero padding: the bare radius.
    keep0 = remove_robot_points(points, sphere, padding_m=0.0)
    assert not keep0[dist < 0.1 - SURFACE_SLACK_M].any()
    assert keep0[dist > 0.1 + SURFACE_SLACK_M].all()


def test_point_on_the_inflated_surface_is_the_robots() -> None:
    # Closed ball: |p - c| == r + padding counts as inside.
    sphere = np.array([[0.0, 0.0, 0.0, 0.25]])
    points = np.array([[0.5, 0.0, 0.0]], dtype=np.float32)
    assert not remove_robot_points(points, sphere, 0.25)[0]


def test_empty_inputs() -> None:
    spheres = np.array([[0.0, 0.0, 0.0, 0.1]])
    assert remove_robot_points(np.empty((0, 3), np.float32), spheres, 0.05).shape == (0,)
    points = np.zeros((5, 3), np.float32)
    keep = remove_robot_points(points, np.empty((0, 4)), 0.05)
    assert keep.shape == (5,) and keep.all()


@pytest.mark.parametrize("n_points", [10, self_filter._GRID_MIN_POINTS + 10])
def test_non_finite_points_are_kept(n_points: int) -> None:
    spheres = np.array([[0.0, 0.0, 0.0, 0.5]])
    points = np.zeros((n_points, 3), np.float32)
    points[0] = np.nan
    points[1] = [np.inf, 0.0, 0.0]
    points[2] = [0.0, -np.inf, np.nan]
    keep = remove_robot_points(points, spheres, 0.0)
    assert keep[:3].all()
    assert not keep[3:].any()


def test_far_points_take_no_exact_test() -> None:
    # Everything far from the robot lands in an "outside" cell: no exact test is needed.
    rng = np.random.default_rng(3)
    spheres = np.c_[rng.uniform(-0.2, 0.2, (30, 3)), np.full(30, 0.05)]
    points = rng.uniform(2.0, 3.0, (50_000, 3)).astype(np.float32)
    grid = self_filter._SphereGrid(spheres)
    assert (grid.lookup(points) == self_filter._OUTSIDE).all()
    assert remove_robot_points(points, spheres, 0.0).all()


def test_rejects_bad_arguments() -> None:
    spheres = np.array([[0.0, 0.0, 0.0, 0.1]])
    with pytest.raises(ValueError):
        remove_robot_points(np.zeros((3, 2), np.float32), spheres, 0.0)
    with pytest.raises(ValueError):
        remove_robot_points(np.zeros((3, 3), np.float32), spheres, -0.1)
    with pytest.raises(ValueError):
        remove_robot_points(np.zeros((3, 3), np.float32), np.array([[0, 0, 0, -1.0]]), 0.0)
