"""Vicon CSV reading, gap filling, joint centres and placement of the UE ADL replay."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.workcell_sim.body import KEYPOINT_INDEX
from services.workcell_sim.mocap import (
    MocapFormatError,
    MocapReplay,
    MocapTrial,
    Placement,
    SubjectCalibration,
    fill_gaps,
    find_static,
    interpolate_gaps,
    kabsch,
    list_trials,
    parse_trial_name,
    read_vicon_csv,
)
from services.workcell_sim.worker import (
    NO_REACH,
    REST_HAND_X,
    SHARED_AREA_X,
    SHARED_AREA_Y,
    region_of,
)

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ue_adl"
needs_data = pytest.mark.skipif(not (DATA / "ADL001").is_dir(), reason="UE ADL data not present")
LANDMARKS = {f"{s}{m}" for s in "LR" for m in ("GTH", "LEP", "MEP", "SPR", "SPU")}
RATE = 100.0


# --- synthetic exports ------------------------------------------------------------------
def vicon_text(names, positions_mm, rate=RATE, subject="SYN001", bom=True) -> str:
    """A Vicon Nexus trajectories export written independently of the reader."""
    lines = [
        "Trajectories",
        f"{rate:g}",
        ",," + ",".join(f"{subject}:{n},," for n in names),
        "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in names),
        ",," + ",".join("mm,mm,mm" for _ in names),
    ]
    for t, frame in enumerate(positions_mm):
        cells = [str(t + 1), "0"]
        for p in frame:
            cells += ["", "", ""] if np.isnan(p).any() else [f"{v:.6f}" for v in p]
        lines.append(",".join(cells))
    return ("\ufeff" if bom else "") + "\n".join(lines) + "\n\nDevices\n100\n"


def rotation(angle: float, axis) -> np.ndarray:
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * skew @ skew


HAND_SHAPE = np.array([[0.0, 0.0, 0.0], [45.0, 5.0, 0.0], [40.0, 35.0, 8.0], [-5.0, 40.0, 3.0]])


def synthetic_motion(n_frames: int = 200, noise_mm: float = 0.0, seed: int = 0):
    """A rigid hand cluster turning and travelling, plus a sternum marker swaying (mm)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / RATE
    cluster = []
    for ti in t:
        r = rotation(0.8 * np.sin(1.3 * ti), [0.3, 1.0, 0.5])
        cluster.append(HAND_SHAPE @ r.T + [200 + 150 * ti, 100 * np.sin(ti), 50 + 30 * ti**2])
    cluster = np.array(cluster)
    sternum = np.stack([50 * np.sin(np.pi * t), -200 + 10 * t, 350 + 5 * np.cos(np.pi * t)], 1)
    truth = np.concatenate([cluster, sternum[:, None]], axis=1)
    return truth, truth + rng.normal(0.0, noise_mm, truth.shape)


NAMES = ("RHAN1", "RHAN2", "RHAN3", "RHAN4", "STRN")


def write_trial(tmp_path: Path, positions_mm, name="SYN001FR3.csv", **kw) -> Path:
    path = tmp_path / name
    path.write_text(vicon_text(NAMES, positions_mm, **kw), encoding="utf-8")
    return path


# --- reader -----------------------------------------------------------------------------
def test_reader_parses_an_export(tmp_path):
    truth, _ = synthetic_motion(50)
    recorded = truth.copy()
    recorded[10:13, 4] = np.nan
    trial = read_vicon_csv(write_trial(tmp_path, recorded))
    assert trial.rate_hz == RATE and trial.marker_names == NAMES
    assert (trial.subject, trial.task, trial.side, trial.repetition) == ("SYN001", "F", "R", 3)
    assert trial.positions.shape == (50, 5, 3) and trial.frames.tolist() == list(range(1, 51))
    np.testing.assert_allclose(trial.marker("RHAN3"), truth[:, 2] / 1000.0, atol=1e-9)
    assert (
        np.isnan(trial.marker("STRN")[10:13]).all() and not np.isnan(trial.marker("STRN")[13]).any()
    )
    assert np.isnan(trial.marker("RFTP")).all(), "an absent marker reads as all gaps"
    assert trial.duration_s == pytest.approx(0.49)


def test_reader_without_bom_and_a_partial_sample(tmp_path):
    truth, _ = synthetic_motion(20)
    text = vicon_text(NAMES, truth, bom=False).splitlines()
    cells = text[7].split(",")
    cells[3] = ""  # one coordinate of RHAN1 missing in frame 3
    text[7] = ",".join(cells)
    path = tmp_path / "SYN001AL1.csv"
    path.write_text("\n".join(text), encoding="utf-8")
    trial = read_vicon_csv(path)
    assert np.isnan(trial.positions[2, 0]).all(), "a sample with a missing coordinate is missing"
    assert trial.task == "A" and trial.side == "L"


def _mutate_line(index: int, new: str):
    def mutate(lines: list[str]) -> list[str]:
        lines[index] = new
        return lines

    return mutate


def _set_cell(line: int, cell: int, value: str):
    def mutate(lines: list[str]) -> list[str]:
        cells = lines[line].split(",")
        cells[cell] = value
        lines[line] = ",".join(cells)
        return lines

    return mutate


MALFORMED = {
    "title": (_mutate_line(0, "Model Outputs"), "line 1"),
    "rate": (_mutate_line(1, "fast"), "line 2"),
    "zero rate": (_mutate_line(1, "0"), "not positive"),
    "names": (_set_cell(2, 3, "SYN001:EXTRA"), "line 3"),
    "duplicate": (_set_cell(2, 5, "SYN001:RHAN1"), "duplicate"),
    "header": (_set_cell(3, 0, "Time"), "line 4"),
    "units": (_mutate_line(4, ",," + ",".join(["in"] * 15)), "line 5"),
    "number": (_set_cell(6, 4, "1.2.3"), ":7:"),
    "extra columns": (lambda lines: [*lines[:6], lines[6] + ",1,2,3", *lines[7:]], "more columns"),
    "no rows": (lambda lines: [*lines[:5], "", *lines[5:]], "no data rows"),
    "short": (lambda lines: lines[:3], "too short"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_files_raise_clear_errors(tmp_path, case):
    mutate, message = MALFORMED[case]
    truth, _ = synthetic_motion(10)
    lines = vicon_text(NAMES, truth, bom=False).splitlines()
    path = tmp_path / "SYN001FR1.csv"
    path.write_text("\n".join(mutate(lines)), encoding="utf-8")
    with pytest.raises(MocapFormatError, match=message):
        read_vicon_csv(path)


def test_binary_file_is_a_format_error(tmp_path):
    path = tmp_path / "SYN001FR1.csv"
    path.write_bytes(b"\xff\xfe\x00Tr\x00a\x99\x80")
    with pytest.raises(MocapFormatError, match="UTF-8"):
        read_vicon_csv(path)


def test_a_mirrored_placement_reflects_about_the_centre_line():
    placement = Placement(np.array([0.3, 0.2, -0.7]))
    points = np.random.default_rng(1).normal(size=(20, 3))
    plain, mirrored = placement.apply(points), placement.mirrored(centre_y=0.25).apply(points)
    np.testing.assert_allclose(mirrored[:, [0, 2]], plain[:, [0, 2]])
    np.testing.assert_allclose(mirrored[:, 1], 0.5 - plain[:, 1])


def test_trial_names_and_listing(tmp_path):
    info = parse_trial_name("x/ADL004CL5.csv")
    assert (info.subject, info.task, info.side, info.repetition) == ("ADL004", "C", "L", 5)
    static = parse_trial_name("ADL004_static.csv")
    assert static.is_static and static.task is None and static.subject == "ADL004"
    for subject in ("ADL001", "ADL002"):
        (tmp_path / subject).mkdir()
        for name in ("_static", "DR1", "FL2", "FL1", "CR1", "AL1"):
            (tmp_path / subject / f"{subject}{name}.csv").write_text("")
    listed = list_trials(tmp_path, participants=[2])
    assert [i.name for i in listed] == [f"ADL002{n}" for n in ("FL1", "FL2", "AL1", "DR1", "CR1")]
    assert len(list_trials(tmp_path)) == 10
    assert find_static(listed[0]) == tmp_path / "ADL002" / "ADL002_static.csv"


# --- gaps -------------------------------------------------------------------------------
@settings(max_examples=50)
@given(
    angle=st.floats(-3.0, 3.0),
    axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
    shift=st.tuples(*[st.floats(-2, 2)] * 3),
)
def test_kabsch_recovers_a_rigid_motion(angle, axis, shift):
    r = rotation(angle, axis)
    source = HAND_SHAPE / 1000.0
    got_r, got_t = kabsch(source, source @ r.T + shift)
    np.testing.assert_allclose(got_r, r, atol=1e-9)
    np.testing.assert_allclose(got_t, shift, atol=1e-9)


def test_rigid_reconstruction_recovers_a_removed_marker(tmp_path):
    truth, noisy = synthetic_motion(200, noise_mm=0.2)
    recorded = noisy.copy()
    recorded[50:121, 1] = np.nan  # 0.7 s: far too long to interpolate
    recorded[150, 1:3] = np.nan  # two of four missing: a fit needs three
    trial = read_vicon_csv(write_trial(tmp_path, recorded))
    filled, report = fill_gaps(trial, max_gap_s=0.0)
    error = np.linalg.norm(filled.marker("RHAN2")[50:121] - truth[50:121, 1] / 1000.0, axis=1)
    assert error.max() < 0.001
    assert report.filled_rigid["RHAN2"] == 71 and report.filled_rigid["RHAN3"] == 0
    assert report.missing_before["RHAN2"] == pytest.approx(72 / 200)
    assert report.missing_after["RHAN2"] == pytest.approx(1 / 200)
    assert set(report.unfilled_markers) == {"RHAN2", "RHAN3"}


def test_rigid_reconstruction_with_a_given_shape(tmp_path):
    truth, _ = synthetic_motion(60)
    recorded = truth.copy()
    recorded[:, 3] = np.nan  # never all four together: the shape must come from elsewhere
    trial = read_vicon_csv(write_trial(tmp_path, recorded))
    shape = (HAND_SHAPE - HAND_SHAPE.mean(axis=0)) / 1000.0
    filled, report = fill_gaps(trial, {"RHAN": shape})
    np.testing.assert_allclose(filled.marker("RHAN4"), truth[:, 3] / 1000.0, atol=1e-6)
    assert report.missing_after["RHAN4"] == 0.0


def test_interpolation_fills_short_interior_gaps_only(tmp_path):
    truth, _ = synthetic_motion(200)
    recorded = truth.copy()
    recorded[30:40, 4] = np.nan  # 0.1 s: filled
    recorded[100:150, 4] = np.nan  # 0.5 s: too long
    recorded[0:5, 4] = np.nan  # at the start: nothing to interpolate from on one side
    trial = read_vicon_csv(write_trial(tmp_path, recorded))
    filled, report = fill_gaps(trial, max_gap_s=0.2)
    sternum = filled.marker("STRN")
    np.testing.assert_allclose(sternum[30:40], truth[30:40, 4] / 1000.0, atol=2e-4)
    assert np.isnan(sternum[100:150]).all() and np.isnan(sternum[0:5]).all()
    assert report.filled_interpolated["STRN"] == 10
    assert report.missing_before["STRN"] == pytest.approx(65 / 200)
    assert report.missing_after["STRN"] == pytest.approx(55 / 200)
    assert report.unfilled_markers == ("STRN",)
    assert report.absent_markers == ()
    assert "STRN" not in report.summary() and "SYN001FR3" in report.summary()


def test_cubic_interpolation_is_exact_for_a_cubic():
    t = np.arange(40, dtype=float)
    series = np.stack([1 + 2 * t - 0.1 * t**2 + 0.003 * t**3, np.sin(0 * t), t], axis=1)
    holed = series.copy()
    holed[18:23] = np.nan
    filled, counts = interpolate_gaps(holed, RATE, max_gap_s=0.05)
    np.testing.assert_allclose(filled, series, atol=1e-9)
    assert counts.tolist() == [5]


def test_gap_longer_than_the_limit_is_left(tmp_path):
    holed = np.tile(np.arange(30.0)[:, None], (1, 3))
    holed[10:20] = np.nan
    filled, counts = interpolate_gaps(holed, RATE, max_gap_s=0.09)
    assert np.isnan(filled[10:20]).all() and counts.tolist() == [0]


# --- the real UE ADL data ---------------------------------------------------------------
@functools.cache
def adl001() -> dict[str, MocapTrial]:
    return {i.name: read_vicon_csv(i.path) for i in list_trials(DATA, participants=["ADL001"])}


@functools.cache
def adl001_calibration() -> SubjectCalibration:
    return SubjectCalibration.load(DATA / "ADL001" / "ADL001_static.csv")


@functools.cache
def adl001_replays() -> dict[str, MocapReplay]:
    cal = adl001_calibration()
    return {name: MocapReplay(trial, calibration=cal) for name, trial in adl001().items()}


@needs_data
def test_every_adl001_trial_loads():
    trials = adl001()
    assert len(trials) == 40
    assert {(t.task, t.side) for t in trials.values()} == {(a, s) for a in "FADC" for s in "LR"}
    for trial in trials.values():
        assert trial.rate_hz == 100.0 and len(trial.marker_names) == 49
        assert trial.subject == "ADL001" and 1 <= trial.repetition <= 5
        assert np.nanmax(np.abs(trial.positions)) < 2.0, "metres, not millimetres"
    static = read_vicon_csv(DATA / "ADL001" / "ADL001_static.csv")
    assert static.info.is_static and not np.isnan(static.positions).any()


@needs_data
def test_real_gaps_are_the_static_only_landmarks():
    for name, replay in adl001_replays().items():
        report = replay.gap_report
        assert set(report.absent_markers) == LANDMARKS, name
        assert 0.15 < report.overall_missing() < 0.25
        assert report.overall_missing(include_absent=False) < 0.01
        assert report.overall_missing(after=True, include_absent=False) < 0.001


@needs_data
def test_joint_centres_exist_for_nearly_every_frame():
    for name, replay in adl001_replays().items():
        missing = replay.gap_report.joints_missing
        for side in "lr":
            for joint in ("shoulder", "elbow", "wrist", "hand", "fingertip"):
                assert missing[f"{side}_{joint}"] < 0.05, (name, joint)
        assert np.isfinite(replay.poses).all()


@needs_data
def test_segment_lengths_are_plausible_and_stable():
    for name, replay in adl001_replays().items():
        for side in "lr":
            lengths = replay.centres.segment_lengths(side)
            upper, fore = lengths["upper_arm"], lengths["forearm"]
            assert 0.22 < np.nanmean(upper) < 0.38, (name, side)
            assert 0.18 < np.nanmean(fore) < 0.32, (name, side)
            assert np.nanstd(upper) < 0.02 and np.nanstd(fore) < 0.02, (name, side)


@needs_data
def test_reach_targets_fall_on_the_table_in_the_shared_area():
    for name, replay in adl001_replays().items():
        truth = replay.truth
        if replay.trial.task in ("F", "A"):
            x, y, z = replay.target
            assert abs(z) < 0.1, name
            assert SHARED_AREA_X[0] <= x <= SHARED_AREA_X[1], name
            assert SHARED_AREA_Y[0] <= y <= SHARED_AREA_Y[1], name
            assert truth.region == region_of(replay.target) >= 0
            assert replay.truth_at(0.5 * (truth.start_s + truth.end_s)) == truth
        else:
            assert truth.region == -1
            assert replay.truth_at(0.5 * (truth.start_s + truth.end_s)) == NO_REACH
        assert truth.hand == {"L": "left", "R": "right"}[replay.trial.side]


@needs_data
def test_forward_reaches_go_to_the_box_on_the_hand_side():
    regions = {n: r.truth.region for n, r in adl001_replays().items()}
    assert {regions[f"ADL001FL{k}"] for k in range(1, 6)} == {3}
    assert {regions[f"ADL001FR{k}"] for k in range(1, 6)} == {5}


@needs_data
def test_reach_timing_brackets_the_movement():
    for name, replay in adl001_replays().items():
        truth, rate = replay.truth, replay.rate_hz
        assert 0.0 < truth.start_s < truth.end_s - 0.3 < replay.duration, name
        hand = replay.poses[:, KEYPOINT_INDEX[f"{replay.hand[0]}_hand"]]
        start, end = round(truth.start_s * rate), round(truth.end_s * rate)
        travel = np.linalg.norm(hand - hand[0], axis=1)
        assert travel[start] < 0.05 * travel.max(), f"{name}: still near rest at the start"
        if replay.trial.task in ("F", "A"):
            assert travel[end] > 0.9 * travel.max(), "near the farthest point when it ends"


@needs_data
def test_replay_poses_interpolate_and_sit_at_the_table():
    replay = adl001_replays()["ADL001FR3"]
    k = 40
    np.testing.assert_allclose(replay.pose_at(k / replay.rate_hz).points, replay.poses[k])
    halfway = replay.pose_at((k + 0.5) / replay.rate_hz).points
    np.testing.assert_allclose(halfway, 0.5 * (replay.poses[k] + replay.poses[k + 1]))
    np.testing.assert_allclose(replay.pose_at(1e6).points, replay.poses[-1])
    start = replay.pose_at(0.0)
    hands = 0.5 * (start["l_hand"] + start["r_hand"])
    assert hands[0] == pytest.approx(REST_HAND_X, abs=0.15), "hands start near the rest line"
    assert 0.0 < start["l_hand"][2] < 0.1 and 0.0 < start["r_hand"][2] < 0.1
    z = replay.poses[..., 2]
    order = [KEYPOINT_INDEX[n] for n in ("head", "neck", "sternum", "pelvis")]
    assert (np.diff(z[:, order], axis=1) < 0).all(), "head above neck above sternum above pelvis"
    assert 0.2 < replay.dims.upper_arm_length < 0.38 and 1.4 < replay.dims.stature < 2.0
