from types import SimpleNamespace

import numpy as np
import pytest

from common.geometry import look_at
from services.sensor_fusion.validation import (
    PersonBox,
    VerdictBook,
    shares_in_person_boxes,
    with_depth_extent,
)

CAMERA = SimpleNamespace(width=100, height=80, fx=50.0, fy=50.0, cx=49.5, cy=39.5,
                         pose_cell_from_camera=look_at((0, 0, 1), (5, 0, 1)))  # fmt: skip


def _column(y: float, n: int = 200) -> np.ndarray:
    """A vertical line of points 3 m in front of the camera at lateral offset y."""
    return np.column_stack([np.full(n, 3.0), np.full(n, y), np.linspace(0.5, 1.5, n)])


def _in_any_box(points: np.ndarray, boxes: list[PersonBox]) -> float | None:
    shares = shares_in_person_boxes(points, boxes, CAMERA, confident_score=0.0)
    return None if shares is None else shares[1]


def test_fraction_inside_boxes():
    points = _column(0.0)
    col_centre = 49.5  # y = 0 projects onto the image centre column
    box = PersonBox(col_centre - 5, 0, col_centre + 5, 80)
    assert _in_any_box(points, [box]) == pytest.approx(1.0)
    half = PersonBox(col_centre - 5, 39.5, col_centre + 5, 80)
    assert _in_any_box(points, [half]) == pytest.approx(0.5, abs=0.02)
    assert _in_any_box(points, []) == 0.0
    behind = points.copy()
    behind[:, 0] = -3.0
    assert _in_any_box(behind, [box]) is None


def test_shares_in_confident_boxes_and_in_any_box():
    points = _column(0.0)
    confident = PersonBox(44.5, 39.5, 54.5, 80, score=0.8)  # the lower half
    doubted = PersonBox(44.5, 0, 54.5, 39.5, score=0.3)  # the upper half
    shares = shares_in_person_boxes(points, [doubted, confident], CAMERA, confident_score=0.5)
    assert shares == pytest.approx((0.5, 1.0), abs=0.02)
    assert shares_in_person_boxes(points, [doubted], CAMERA, 0.5) == pytest.approx(
        (0.0, 0.5), abs=0.02
    )
    assert shares_in_person_boxes(points, [], CAMERA, 0.5) == (0.0, 0.0)
    behind = points.copy()
    behind[:, 0] = -3.0
    assert shares_in_person_boxes(behind, [confident], CAMERA, 0.5) is None


def test_a_cluster_is_a_person_until_shown_otherwise():
    book = VerdictBook(threshold=0.7, max_age_s=2.0, confirmations=1)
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
    # A clock stepped back by an hour: the decoy's verdict is from its future, not recent.
    book.record(7, 0.2, time_s=1.0)
    assert book.label(7, 1.5)[0] == "not_person"
    assert book.label(7, 1.0 - 3600.0)[0] == "unverified"


def test_one_missed_detection_never_hides_a_worker():
    book = VerdictBook(threshold=0.7, confirmations=3)
    book.record(1, 0.95, time_s=0.0, points=500)
    book.record(1, 0.0, time_s=0.5, points=500)  # the detector missed the worker once
    book.record(1, 0.1, time_s=1.0, points=500)  # and twice
    assert book.label(1, 1.1, 500)[0] == "person"
    book.record(1, 0.9, time_s=1.5, points=500)  # seen again: the count starts over
    book.record(1, 0.0, time_s=2.0, points=500)
    book.record(1, 0.0, time_s=2.5, points=500)
    assert book.label(1, 2.6, 500)[0] == "person"
    for t in (3.0, 3.5, 4.0, 4.5):  # missed again and again (closed-loop seed 203): a person
        book.record(1, 0.0, time_s=t, points=500)
    assert book.label(1, 4.6, 500)[0] == "person"
    book.record(2, 0.0, time_s=0.0, points=300)  # a decoy, never in a box
    book.record(2, 0.0, time_s=0.5, points=300)
    assert book.label(2, 0.6, 300)[0] == "unverified"
    book.record(2, 0.0, time_s=1.0, points=300)
    assert book.label(2, 1.1, 300)[0] == "not_person"


def test_a_cluster_in_a_doubted_box_is_never_turned_down():
    book = VerdictBook(threshold=0.7, confirmations=3)
    # Closed-loop seed 140: the detector scored the worker 0.2-0.47 check after check, under
    # its confidence; the worker must not become a decoy.
    for t in (0.0, 0.5, 1.0, 1.5, 2.0):
        book.record(4, 0.0, time_s=t, points=3600, fraction_doubted=0.95)
    assert book.label(4, 2.1, 3600)[0] == "unverified"
    for t in (2.5, 3.0, 3.5):  # then in no box at all, three checks running
        book.record(4, 0.0, time_s=t, points=3600, fraction_doubted=0.0)
    assert book.label(4, 3.6, 3600)[0] == "not_person"
    book.record(4, 0.0, time_s=4.0, points=3600, fraction_doubted=0.9)  # a doubted box again
    assert book.label(4, 4.1, 3600)[0] == "unverified"
    book.record(4, 0.0, time_s=4.5, points=3600, fraction_doubted=0.0)  # the count restarted
    book.record(4, 0.0, time_s=5.0, points=3600, fraction_doubted=0.0)
    assert book.label(4, 5.1, 3600)[0] == "unverified"
    book.record(6, 0.0, time_s=0.0, points=300, fraction_doubted=0.0)  # two misses,
    book.record(6, 0.0, time_s=0.5, points=300, fraction_doubted=0.0)
    book.record(6, 0.0, time_s=1.0, points=300, fraction_doubted=0.7)  # a doubt resets them
    book.record(6, 0.0, time_s=1.5, points=300, fraction_doubted=0.0)
    book.record(6, 0.0, time_s=2.0, points=300, fraction_doubted=0.0)
    assert book.label(6, 2.1, 300)[0] == "unverified"
    book.record(6, 0.0, time_s=2.5, points=300, fraction_doubted=0.5)  # mostly outside: a miss
    assert book.label(6, 2.6, 300)[0] == "not_person"
    book.record(5, 0.9, time_s=0.0, points=500, fraction_doubted=0.9)
    book.record(5, 0.0, time_s=0.5, points=500, fraction_doubted=0.9)
    assert book.label(5, 0.6, 500)[0] == "person", "a doubted box does not demote a person"


def test_a_cluster_that_grew_since_its_verdict_is_unverified():
    book = VerdictBook(confirmations=1)
    book.record(3, 0.0, time_s=0.0, points=400)  # the mannequin
    assert book.label(3, 0.1, 420)[0] == "not_person"
    # A worker steps up to the mannequin and the merged cluster keeps the mannequin's id.
    assert book.label(3, 0.2, 900)[0] == "unverified"


def test_a_box_ends_behind_the_person():
    depth = np.full((80, 100), 6.0)  # the far wall
    depth[10:70, 40:60] = 2.5  # the person fills the middle of the box
    depth[0:5, :] = 0.0  # no reading
    (box,) = with_depth_extent([PersonBox(35, 5, 65, 75)], depth, margin_m=0.8)
    assert box.far_m == pytest.approx(3.3)
    person, coat_rack = _column(0.0), _column(0.0)
    coat_rack[:, 0] = 4.0  # straight behind the person, 1.5 m further
    assert _in_any_box(person, [box]) == pytest.approx(1.0)
    assert _in_any_box(coat_rack, [box]) == 0.0
    (unbounded,) = with_depth_extent([PersonBox(0, 0, 100, 4)], depth)
    assert unbounded.far_m == np.inf, "no depth: the box is not cut short"


def _block(x0: float, n: int = 400, seed: int = 0) -> np.ndarray:
    """A cluster's points: a 0.2 x 0.2 x 0.4 m block from x0."""
    rng = np.random.default_rng(seed)
    return rng.uniform((x0, 0.0, 1.0), (x0 + 0.2, 0.2, 1.4), (n, 3))


def _decoy(book: VerdictBook, points: np.ndarray) -> None:
    for t in (0.0, 0.5, 1.0):
        book.record(3, 0.0, time_s=t, points=points, fraction_doubted=0.0)
    assert book.label(3, 1.1, points)[0] == "not_person"


def test_a_decoy_verdict_holds_only_for_the_decoy_as_it_was_checked():
    book = VerdictBook(threshold=0.7, confirmations=3)
    mannequin = _block(1.0)
    _decoy(book, mannequin)
    # Its points move with the sensor's noise, a centimetre: still the decoy.
    jittered = mannequin + np.random.default_rng(1).normal(0.0, 0.01, mannequin.shape)
    assert book.label(3, 1.2, jittered)[0] == "not_person"
    # A worker in front of it, hiding most of it: as many points, but where it was not.
    hidden = np.vstack([mannequin[:100], _block(0.75, 300, seed=2)])
    assert len(hidden) == len(mannequin)
    assert book.label(3, 1.2, hidden) == ("unverified", 0.0)
    # The next check starts afresh: one miss does not make the worker a decoy again.
    book.record(3, 0.0, time_s=1.5, points=hidden, fraction_doubted=0.0)
    assert book.label(3, 1.6, hidden)[0] == "unverified"


def test_a_worker_merged_with_a_decoy_is_part_of_the_cluster():
    book = VerdictBook(threshold=0.7, confirmations=3)
    mannequin = _block(1.0)
    _decoy(book, mannequin)
    merged = np.vstack([mannequin, _block(1.2, 460, seed=3)])
    assert book.label(3, 1.2, merged)[0] == "unverified"  # grown: unverified
    # The detector boxes the worker with confidence, 53 % of the merged cluster: no miss.
    for t in (1.5, 2.0, 2.5, 3.0):
        book.record(3, 0.53, time_s=t, points=merged, fraction_doubted=0.53)
    assert book.label(3, 3.1, merged)[0] == "unverified"
    # Under `part_threshold`, checks are misses as before.
    for t in (3.5, 4.0, 4.5):
        book.record(3, 0.2, time_s=t, points=merged, fraction_doubted=0.2)
    assert book.label(3, 4.6, merged)[0] == "not_person"
    with pytest.raises(ValueError, match="part_threshold"):
        VerdictBook(threshold=0.7, part_threshold=0.8)
