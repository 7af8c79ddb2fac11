"""The closest pair between a person's points and the robot's link spheres (Costanzo eq. 8).

Consumes the points of one human cluster (cell frame) and the robot's link spheres
(`RobotState.link_spheres`, rows x, y, z, radius, with the link index of each); produces the
distance, the human point, the nearest point on the robot's surface, the robot link and the
index of the human point (to look up its temperature), and for every sphere its own distance
to its nearest human point and that point (another sphere may come nearer faster). Pure
numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

# Blocks of points keep the (points x spheres) distance matrix in cache for large clusters.
_BLOCK = 4096


@dataclass(frozen=True)
class ClosestPair:
    distance_m: float  # surface to point; negative when the point is inside a sphere
    human_point: NDArray[np.float64]
    robot_point: NDArray[np.float64]
    link_index: int
    point_index: int
    sphere_index: int
    sphere_gaps: NDArray[np.float64]  # (N,) each sphere's surface to its nearest point
    sphere_nearest: NDArray[np.float64]  # (N, 3) that point

    def nearer(self, other: ClosestPair) -> ClosestPair:
        """This pair, its spheres' gaps and nearest points over both pairs' points."""
        take = other.sphere_gaps < self.sphere_gaps
        return replace(
            self,
            sphere_gaps=np.where(take, other.sphere_gaps, self.sphere_gaps),
            sphere_nearest=np.where(take[:, None], other.sphere_nearest, self.sphere_nearest),
        )


def closest_pair(
    points: NDArray[np.floating], spheres: NDArray[np.floating], sphere_link: NDArray[np.integer]
) -> ClosestPair | None:
    """The closest human-point / robot-surface pair, or None without points or spheres."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    spheres = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    if len(points) == 0 or len(spheres) == 0:
        return None
    centres, radii = spheres[:, :3], spheres[:, 3]
    centre_sq = (centres**2).sum(axis=1)
    best = (np.inf, -1, -1)
    nearest_index = np.zeros(len(spheres), dtype=np.int64)
    nearest_gap = np.full(len(spheres), np.inf)
    for start in range(0, len(points), _BLOCK):
        block = points[start : start + _BLOCK]
        # |p - c|^2 expanded: one matrix product instead of a (P, N, 3) difference array.
        squared = (block**2).sum(axis=1)[:, None] - 2.0 * (block @ centres.T) + centre_sq
        gaps = np.sqrt(np.maximum(squared, 0.0)) - radii
        rows = np.argmin(gaps, axis=0)
        block_best = gaps[rows, np.arange(len(spheres))]
        better = block_best < nearest_gap
        nearest_gap[better], nearest_index[better] = block_best[better], start + rows[better]
        flat = int(np.argmin(gaps))
        i, j = divmod(flat, len(spheres))
        if gaps[i, j] < best[0]:
            best = (float(gaps[i, j]), start + i, j)
    _, i, j = best
    nearest = points[nearest_index]
    sphere_gaps = np.linalg.norm(nearest - centres, axis=1) - radii  # free of the rounding
    human = points[i]
    # The winner's distance exactly, free of the expansion's rounding.
    distance = float(np.linalg.norm(human - centres[j]) - radii[j])
    direction = human - centres[j]
    norm = float(np.linalg.norm(direction))
    # A point at a sphere's centre has no direction to it: any surface point is as close.
    unit = direction / norm if norm > 1e-12 else np.array([1.0, 0.0, 0.0])
    robot = centres[j] + radii[j] * unit
    return ClosestPair(distance, human.copy(), robot, int(sphere_link[j]), i, j, sphere_gaps,
                       nearest)  # fmt: skip


def robot_gaps(points: NDArray[np.floating], spheres: NDArray[np.floating]) -> NDArray[np.float64]:
    """Each point's gap (P,) to the nearest sphere surface; inf without spheres."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    spheres = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    gaps = np.full(len(points), np.inf)
    if len(spheres) == 0:
        return gaps
    for start in range(0, len(points), _BLOCK):
        block = points[start : start + _BLOCK]
        distances = np.linalg.norm(block[:, None, :] - spheres[None, :, :3], axis=2)
        gaps[start : start + _BLOCK] = (distances - spheres[None, :, 3]).min(axis=1)
    return gaps
