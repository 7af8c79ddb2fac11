import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.sensor_fusion.closest import closest_pair


def test_hand_computed_pair():
    points = np.array([[2.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    spheres = np.array([[0.0, 0.0, 0.0, 0.5], [0.0, 2.0, 0.0, 0.25]])
    pair = closest_pair(points, spheres, np.array([4, 7]))
    assert np.isclose(pair.distance_m, 0.75)  # (0, 3, 0) to the sphere at y = 2, r = 0.25
    assert pair.link_index == 7 and pair.point_index == 1 and pair.sphere_index == 1
    assert np.allclose(pair.robot_point, [0.0, 2.25, 0.0])
    assert np.allclose(pair.human_point, [0.0, 3.0, 0.0])


def test_empty_inputs():
    assert closest_pair(np.zeros((0, 3)), np.ones((2, 4)), np.zeros(2, int)) is None
    assert closest_pair(np.ones((2, 3)), np.zeros((0, 4)), np.zeros(0, int)) is None


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 9000), st.integers(1, 30), st.integers(0, 2**32 - 1))
def test_against_brute_force(n_points, n_spheres, seed):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-2, 2, (n_points, 3))
    spheres = np.column_stack(
        [rng.uniform(-1, 1, (n_spheres, 3)), rng.uniform(0.02, 0.2, n_spheres)]
    )
    pair = closest_pair(points, spheres, np.arange(n_spheres))
    gaps = np.linalg.norm(points[:, None] - spheres[None, :, :3], axis=2) - spheres[:, 3]
    assert np.isclose(pair.distance_m, gaps.min())
    surface_gap = np.linalg.norm(pair.robot_point - spheres[pair.sphere_index, :3])
    assert np.isclose(surface_gap, spheres[pair.sphere_index, 3])
    assert np.isclose(np.linalg.norm(pair.human_point - pair.robot_point), abs(pair.distance_m))
    # Every sphere's own nearest point (blocks of 4096 points included).
    assert np.allclose(pair.sphere_gaps, gaps.min(axis=0))
    nearest_gaps = np.linalg.norm(pair.sphere_nearest - spheres[:, :3], axis=1) - spheres[:, 3]
    assert np.allclose(nearest_gaps, gaps.min(axis=0))


def test_the_spheres_nearest_points_over_two_clusters():
    spheres = np.array([[0.0, 0.0, 0.0, 0.5], [0.0, 2.0, 0.0, 0.25]])
    near_first = closest_pair(np.array([[1.0, 0.0, 0.0]]), spheres, np.array([1, 2]))
    near_second = closest_pair(np.array([[0.0, 2.5, 0.0]]), spheres, np.array([1, 2]))
    both = near_first.nearer(near_second)
    assert both.distance_m == near_first.distance_m and both.sphere_index == 0
    assert np.allclose(both.sphere_gaps, [0.5, 0.25])
    assert np.allclose(both.sphere_nearest, [[1.0, 0.0, 0.0], [0.0, 2.5, 0.0]])
