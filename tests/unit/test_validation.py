from types import SimpleNamespace

import numpy as np
import pytest

from common.geometry import look_at
from services.sensor_fusion.validation import PersonBox, VerdictBook, fraction_in_person_boxes

CAMERA = SimpleNamespace(width=100, height=80, fx=50.0, fy=50.0, cx=49.5, cy=39.5,
                         pose_cell_from_camera=look_at((0, 0, 1), (5, 0, 1)))  # fmt: skip


def _column(y: float, n: int = 200) -> np.ndarray:
    """A vertical line of points 3 m in front of the camera at lateral offset y."""
    return np.column_stack([np.full(n, 3.0), np.full(n, y), np.linspace(0.5, 1.5, n)])


def test_fraction_inside_boxes():
    points = _column(0.0)
    col_centre = 49.5  # y = 0 projects onto the image centre column
    box = PersonBox(col_centre - 5, 0, col_centre + 5, 80)
    assert fraction_in_person_boxes(points, [box], CAMERA) == pytest.approx(1.0)
    half = PersonBox(col_centre - 5, 39.5, col_centre + 5, 80)
    assert fraction_in_person_boxes(points, [half], CAMERA) == pytest.approx(0.5, abs=0.02)
    assert fraction_in_person_boxes(points, [], CAMERA) == 0.0
    behind = points.copy()
    behind[:, 0] = -3.0
    assert fraction_in_person_boxes(behind, [box], CAMERA) is None


def test_a_cluster_is_a_person_until_shown_otherwise():
    book = VerdictBook(threshold=0.7, max_age_s=2.0)
    assert book.label(7, 0.0) == ("unverified", 0.0) and book.is_person(7, 0.0)
    book.record(7, 0.2, time_s=1.0)  # the mannequin: the detector boxes little of it
    assert book.label(7, 1.5)[0] == "not_person" and not book.is_person(7, 1.5)
    assert book.is_person(7, 3.5), "an old verdict no longer counts"
    book.record(8, 0.9, time_s=1.0)
    assert book.label(8, 1.1) == ("person", 0.9)
    book.record(9, None, time_s=1.0)  # out of the detector camera's view: no verdict
    assert book.label(9, 1.1)[0] == "unverified"
    book.forget({8})
    assert book.label(7, 1.5)[0] == "unverified"
