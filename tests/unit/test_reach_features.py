"""F-PREMO features and the semi-automatic labels, against hand-built examples."""

from __future__ import annotations

import numpy as np
import pytest

from services.predictor.dataset import FrameTable, retimed
from services.predictor.features import (
    FeatureConfig,
    FeatureHistory,
    feature_vector,
    occupancy,
)
from services.predictor.labelling import LabelConfig, Reach, label_frames
from services.predictor.recording import (
    ReachMark,
    Recording,
    RecordingBuilder,
    RecordingError,
    enclosing_regions,
)

SMALL = FeatureConfig(roi_min_m=(0.0, 0.0, 0.0), roi_size_m=0.2, voxel_m=0.1, k0=1, kappa0=2,
                      kappa1=1, frame_period_s=0.1)  # fmt: skip


def voxel_centre(ix: int, iy: int, iz: int, config: FeatureConfig = SMALL) -> list[float]:
    return [config.roi_min_m[a] + (i + 0.5) * config.voxel_m for a, i in enumerate((ix, iy, iz))]


def test_default_layout_sizes():
    config = FeatureConfig()
    assert (config.grid, config.n_voxels, config.n_features) == (10, 1000, 4000)
    assert config.history_frames == 2 * 6 + 6 + 1


def test_occupancy_index_is_x_major_and_ignores_points_outside():
    points = np.array([voxel_centre(1, 0, 0), voxel_centre(0, 1, 1), voxel_centre(0, 1, 1),
                       [-0.01, 0.05, 0.05], [0.05, 0.25, 0.05], [np.nan, 0.0, 0.0]])  # fmt: skip
    f = occupancy(points, SMALL)
    expected = np.zeros(8, np.int8)
    expected[(1 * 2 + 0) * 2 + 0] = 1
    expected[(0 * 2 + 1) * 2 + 1] = 1
    np.testing.assert_array_equal(f, expected)
    assert occupancy(np.zeros((0, 3)), SMALL).sum() == 0


def test_feature_vector_layout_by_hand():
    # k0 = 1, kappa0 = 2, kappa1 = 1: F = [f(t); f(t) - f(t-1); f(t-2) - f(t-3)].
    frames = [np.array(v, np.int8) for v in (
        [1, 0, 0, 0, 1, 0, 0, 0],  # f(t)
        [0, 1, 0, 0, 1, 0, 0, 0],  # f(t-1)
        [0, 0, 1, 0, 0, 0, 0, 0],  # f(t-2)
        [0, 0, 0, 1, 0, 0, 0, 1],  # f(t-3)
    )]  # fmt: skip
    expected = np.array(
        [1, 0, 0, 0, 1, 0, 0, 0,
         1, -1, 0, 0, 0, 0, 0, 0,
         0, 0, 1, -1, 0, 0, 0, -1], np.int8)  # fmt: skip
    vector = feature_vector(frames, SMALL)
    assert vector.dtype == np.int8 and set(np.unique(vector)) <= {-1, 0, 1}
    np.testing.assert_array_equal(vector, expected)


def test_history_waits_for_enough_frames_and_never_mixes_across_a_gap():
    history = FeatureHistory(SMALL)
    frame = np.ones(8, np.int8)
    assert [history.push(0.1 * i, frame) is None for i in range(4)] == [True] * 3 + [False]
    # 0.5 s gap (5 periods > 2.5): the history starts again.
    assert history.push(0.3 + 0.5, frame) is None
    assert history.gaps == 1
    results = [history.push(0.8 + 0.1 * i, frame) for i in range(1, 4)]
    assert results[0] is None and results[1] is None and results[2] is not None
    assert history.push(0.5, frame) is None  # a stamp going backwards breaks it too
    assert history.gaps == 2


def test_a_dropped_frame_is_stood_in_for_by_its_neighbour():
    history = FeatureHistory(SMALL)  # F(t) = [f(t); f(t) - f(t-1); f(t-2) - f(t-3)]
    frames = {i: np.eye(8, dtype=np.int8)[i] for i in range(8)}
    for i in range(4):
        history.push(0.1 * i, frames[i])
    # Frame 4 never arrives (two periods between stamps, less than the 2.5 of a gap): F(5)
    # takes frame 3 for t-1 and then must go older: frame 2 cannot be both t-1 and t-2.
    vector = history.push(0.5, frames[5])
    assert history.gaps == 0 and vector is not None
    expected = feature_vector([frames[5], frames[3], frames[2], frames[1]], SMALL)
    np.testing.assert_array_equal(vector, expected)
    # With jitter the lags still find their frames.
    for t in (0.61, 0.7, 0.8):
        history.push(t, frames[6])
    assert history.push(0.91, frames[7]) is not None


def test_a_second_frame_of_a_capture_is_dropped_not_a_break():
    """Two sensor fusion replicas send every capture twice: the history goes on."""
    history = FeatureHistory(SMALL)
    frame = np.ones(8, np.int8)
    results = []
    for i in range(4):
        results.append(history.push(0.1 * i, frame))
        assert history.push(0.1 * i, frame) is None
    assert results[3] is not None
    assert (history.gaps, history.duplicates) == (0, 4)


def test_stamps_that_barely_advance_hold_a_bounded_history():
    history = FeatureHistory(SMALL)
    for i in range(10_000):
        history.push(1e-9 * (i + 1), np.ones(8, np.int8))
    assert len(history._frames) <= 4 * (SMALL.history_frames + 1)


def test_no_frame_near_enough_means_no_features():
    history = FeatureHistory(SMALL)
    for t in (0.0, 0.1, 0.2, 0.3):
        history.push(t, np.ones(8, np.int8))
    # 0.24 s later: within the gap limit (0.25 s), but nothing within a period of t - 1.
    assert history.push(0.54, np.ones(8, np.int8)) is None
    assert history.gaps == 0


def test_bad_feature_settings_are_refused():
    with pytest.raises(ValueError):
        FeatureConfig(roi_size_m=1.05, voxel_m=0.1)
    with pytest.raises(ValueError):
        FeatureConfig(kappa0=0)
    with pytest.raises(ValueError, match="unknown"):
        FeatureConfig.from_dict({"voxel": 0.1})


# --- labelling ------------------------------------------------------------------------------
BOX = {3: (np.array([0.0, 0.0, 0.0]), np.array([0.1, 0.1, 0.1]))}
INSIDE, OUTSIDE = [0.05, 0.05, 0.05], [0.5, 0.5, 0.5]


def run_labels(inside_frames: set[int], marks, n: int = 40, s_timer: float = 0.2):
    stamps = np.arange(n) * 0.05
    hands = np.array([INSIDE if i in inside_frames else OUTSIDE for i in range(n)], float)
    return label_frames(stamps, hands, tuple(marks), BOX, LabelConfig(s_timer_s=s_timer))


def test_a_reach_ends_when_the_hand_settles_in_its_region():
    # Start marked at frame 2 (0.1 s); the hand flicks in at frame 6 (one frame, too short),
    # then enters at frame 10 and stays 6 frames (0.3 s > s_timer 0.2 s).
    labels, reaches = run_labels({6, *range(10, 16)}, [ReachMark(0.1, 3)])
    expected = np.full(40, -1)
    expected[2:11] = 3
    np.testing.assert_array_equal(labels, expected)
    assert reaches[0].region == 3 and reaches[0].end_s == pytest.approx(0.5)


def test_a_reach_that_never_settles_is_no_region():
    labels, reaches = run_labels({6, 7, 20, 21}, [ReachMark(0.1, 3)])  # 0.1 s stays only
    assert (labels == -1).all()
    assert reaches[0].region == -1 and reaches[0].end_s is None


def test_a_reach_is_over_at_the_next_mark_and_unknown_regions_stay_unlabelled():
    # The second mark comes before the hand settles for the first; a region with no volume.
    labels, reaches = run_labels(set(range(20, 30)), [ReachMark(0.1, 3), ReachMark(0.5, 3),
                                                      ReachMark(1.6, 7)])  # fmt: skip
    assert reaches[0].region == -1
    assert reaches[1].region == 3 and (labels[10:21] == 3).all() and (labels[:10] == -1).all()
    assert reaches[2].region == -1 and (labels[21:] == -1).all()


def test_recording_round_trip_and_corrupt_files(tmp_path):
    builder = RecordingBuilder(meta={"source": "test"})
    builder.add_frame(0.0, np.zeros((0, 3)))
    builder.add_frame(0.033, np.ones((5, 3)), truth_hand=np.array([1.0, 2.0, 3.0]))
    builder.add_mark(ReachMark(0.02, 4, 0.5))
    path = builder.build().save(tmp_path / "r.npz")
    loaded = Recording.load(path)
    assert loaded.n_frames == 2 and len(loaded.points_at(0)) == 0 and len(loaded.points_at(1)) == 5
    assert loaded.marks == (ReachMark(0.02, 4, 0.5),) and loaded.meta == {"source": "test"}
    assert set(loaded.regions) == set(range(6))
    assert np.isnan(loaded.truth_hand[0]).all()
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(RecordingError):
        Recording.load(tmp_path / "bad.npz")


def _table_with_a_gap() -> FrameTable:
    """Frames 0-39 at 30 Hz but 20-24 lost; frame i has voxel i set; one reach 0.3-0.6 s."""
    index = np.array([i for i in range(40) if not 20 <= i < 25])
    stamps = 10.0 + index / 30.0
    occupancy = np.zeros((len(index), 1000), dtype=bool)
    occupancy[np.arange(len(index)), index] = True
    labels = np.where((index >= 9) & (index <= 18), 4, -1)
    mark = ReachMark(10.3, 4, 10.6)
    return FrameTable(
        stamps, occupancy, np.column_stack([index, index, index]).astype(float), labels,
        np.where(index >= 9, 0, -1), (mark,), [Reach(10.3, 4, 4, 10.6)],
        meta={"trial": "synthetic"}, regions={4: (np.zeros(3), np.full(3, 0.2))},
    )  # fmt: skip


def test_a_retimed_table_shows_the_motion_faster_at_the_same_frame_rate():
    table = _table_with_a_gap()
    fast = retimed(table, 2.0, 1 / 30)
    shown = np.argmax(fast.occupancy, axis=1)  # which recorded frame each frame shows
    np.testing.assert_array_equal(shown, [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 26, 28, 30, 32, 34,
                                          36, 38])  # fmt: skip
    # The stamps keep the frame rate; the frames that would show the lost ones are lost too.
    np.testing.assert_allclose(np.diff(fast.stamps_s)[:9], 1 / 30)
    np.testing.assert_allclose(fast.stamps_s[10] - fast.stamps_s[9], 4 / 30)
    assert fast.marks == (ReachMark(pytest.approx(10.15), 4, pytest.approx(10.3)),)
    assert fast.reaches[0].start_s == pytest.approx(10.15) and fast.reaches[0].region == 4
    rows = [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 21, 23, 25, 27, 29, 31, 33]  # of the recorded
    np.testing.assert_array_equal(fast.labels, table.labels[rows])
    np.testing.assert_array_equal(fast.reach_index, np.where(fast.stamps_s >= 10.15, 0, -1))
    assert fast.meta == {"trial": "synthetic", "tempo": 2.0}


def test_a_slower_retimed_table_repeats_frames_and_is_refused_a_bad_tempo():
    table = _table_with_a_gap()
    slow = retimed(table, 0.5, 1 / 30)
    shown = np.argmax(slow.occupancy, axis=1)
    assert list(shown[:6]) == [0, 0, 1, 1, 2, 2] or list(shown[:6]) == [0, 1, 1, 2, 2, 3]
    # Every half frame from 0 to 39 but those more than half a frame from a recorded one.
    assert slow.n_frames == 79 - len(np.arange(20.0, 24.5, 0.5))
    assert slow.marks == (ReachMark(pytest.approx(10.6), 4, pytest.approx(11.2)),)
    assert retimed(table, 1.0, 1 / 30) is table
    with pytest.raises(ValueError, match="tempo"):
        retimed(table, 0.0, 1 / 30)


def test_a_table_keeps_its_recording_s_regions_and_tables_without_them_still_load(tmp_path):
    table = _table_with_a_gap()
    loaded = FrameTable.load(table.save(tmp_path / "t.npz"))
    np.testing.assert_array_equal(loaded.regions[4][1], [0.2, 0.2, 0.2])
    assert retimed(table, 1.5, 1 / 30).regions is table.regions
    table.regions = None
    assert FrameTable.load(table.save(tmp_path / "old.npz")).regions is None


def test_enclosing_regions_hold_every_recording_s_volume_of_a_region():
    a = {0: (np.array([0.0, 0.0, 0.0]), np.array([0.1, 0.1, 0.2]))}
    b = {0: (np.array([0.05, -0.02, 0.0]), np.array([0.12, 0.08, 0.2])),
         3: (np.array([1.0, 1.0, 0.0]), np.array([1.1, 1.1, 0.1]))}  # fmt: skip
    merged = enclosing_regions([a, b])
    assert list(merged) == [0, 3]
    np.testing.assert_allclose(merged[0][0], [0.0, -0.02, 0.0])
    np.testing.assert_allclose(merged[0][1], [0.12, 0.1, 0.2])
    assert enclosing_regions([]) == {}
