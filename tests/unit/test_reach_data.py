"""Simulated reach recordings through the whole perception pipeline, and their labels."""

from __future__ import annotations

import os

import numpy as np
import pytest
from sklearn.ensemble import RandomForestClassifier

from services.predictor.dataset import frame_table, table_features
from services.predictor.features import FeatureConfig
from services.predictor.forest import CompiledForest
from services.predictor.labelling import LabelConfig
from services.workcell_sim.body import KEYPOINT_INDEX
from tests.conftest import shared_data
from tools.reach_data.report import (
    AUGMENTED_VIEWS,
    View,
    cache_key,
    retimed_views,
    scaled_views,
    turned_views,
    ue_adl_sources,
)
from tools.reach_data.simulate import (
    UE_ADL_REGIONS,
    SimulatedRecorder,
    procedural_episode,
    record_ue_adl,
    ue_adl_episode,
)


@pytest.fixture(scope="module")
def recorder() -> SimulatedRecorder:
    return SimulatedRecorder(seed=0)


def test_a_ue_adl_forward_reach_is_labelled_with_its_target(recorder):
    path = shared_data("ue_adl", "ADL001", "ADL001FR1.csv")
    episode = ue_adl_episode(path)
    (mark,) = episode.marks
    assert mark.region == UE_ADL_REGIONS[("F", "R")]
    recording = record_ue_adl(recorder, path)
    assert set(recording.regions) == {mark.region}
    assert recording.n_frames == int(episode.duration_s * 30)
    assert min(len(recording.points_at(i)) for i in range(recording.n_frames)) > 500
    table = frame_table(recording, FeatureConfig(), LabelConfig())
    (reach,) = table.reaches
    assert reach.region == mark.region
    # The hand settles in the target box after the start and before the motion ends.
    assert mark.start_s < reach.end_s <= mark.end_s + 0.1
    labelled = table.stamps_s[table.labels == mark.region]
    assert labelled[0] == pytest.approx(mark.start_s, abs=1 / 30) and len(labelled) >= 5
    assert "perception_stage_ms" in recording.meta
    # Real features: the compiled forest gives sklearn's probabilities on every frame.
    features, _ = table_features(table, FeatureConfig())
    forest = RandomForestClassifier(20, random_state=0).fit(
        features, table.labels[-len(features) :]
    )
    compiled = CompiledForest.from_sklearn(forest)
    np.testing.assert_array_equal(compiled.predict_proba_batch(features),
                                  forest.predict_proba(features))  # fmt: skip
    for x in features[::7]:
        np.testing.assert_array_equal(compiled.predict_proba(x), forest.predict_proba(x[None])[0])


def test_a_mirrored_trial_is_the_other_hand_reaching_to_the_other_side():
    path = shared_data("ue_adl", "ADL001", "ADL001AR1.csv")
    plain, mirrored = ue_adl_episode(path), ue_adl_episode(path, mirrored=True)
    assert [m.region for m in mirrored.marks] == [UE_ADL_REGIONS[("A", "L")]]
    assert mirrored.meta["side"] == "L" and mirrored.meta["mirrored"]
    assert mirrored.marks[0].start_s == plain.marks[0].start_s
    # Every keypoint at every time is the plain one with y -> 2 y0 - y (y0 = 0 at the station).
    for t in (0.0, plain.marks[0].start_s, plain.duration_s):
        a, b = plain.motion.pose_at(t).points, mirrored.motion.pose_at(t).points
        np.testing.assert_allclose(b, a * [1.0, -1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(mirrored.meta["target"], np.multiply(plain.meta["target"],
                                                                   [1.0, -1.0, 1.0]))  # fmt: skip


def test_a_rescaled_trial_is_a_similar_person_about_the_resting_hands():
    path = shared_data("ue_adl", "ADL003", "ADL003FL1.csv")
    plain, larger = ue_adl_episode(path), ue_adl_episode(path, scale=1.08)
    assert larger.marks == plain.marks and larger.meta["trial"] == "ADL003FL1-x1.08"
    assert larger.motion.dims.forearm_length == pytest.approx(
        1.08 * plain.motion.dims.forearm_length
    )
    # larger = c + 1.08 (plain - c) for one fixed point c, every keypoint at every time.
    centres = [
        (larger.motion.pose_at(t).points - 1.08 * plain.motion.pose_at(t).points) / (1 - 1.08)
        for t in (0.0, plain.marks[0].start_s + 0.3, plain.duration_s)
    ]
    np.testing.assert_allclose(np.vstack(centres), np.broadcast_to(centres[0][0], (36, 3)),
                               atol=1e-9)  # fmt: skip
    hands = plain.motion.pose_at(0.0).points[[KEYPOINT_INDEX["l_hand"], KEYPOINT_INDEX["r_hand"]]]
    assert np.linalg.norm(centres[0][0] - hands.mean(axis=0)) < 0.03


def test_a_turned_trial_is_the_person_standing_turned_about_the_shoulders():
    path = shared_data("ue_adl", "ADL002", "ADL002AL2.csv")
    plain, turned = ue_adl_episode(path), ue_adl_episode(path, yaw_deg=10.0)
    assert turned.marks == plain.marks and turned.meta["trial"] == "ADL002AL2-yaw10"
    c, s = np.cos(np.radians(10.0)), np.sin(np.radians(10.0))
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    # turned = R (plain - c) + c about one vertical axis through the shoulders at rest, every
    # keypoint at every time: heights unchanged, distances to the axis unchanged.
    a0, b0 = plain.motion.pose_at(0.0).points, turned.motion.pose_at(0.0).points
    axis = np.linalg.solve(np.eye(2) - turn[:2, :2], (b0 - a0 @ turn.T)[0, :2])
    for t in (0.0, plain.marks[0].start_s + 0.3, plain.duration_s):
        a, b = plain.motion.pose_at(t).points, turned.motion.pose_at(t).points
        centre = np.r_[axis, 0.0]
        np.testing.assert_allclose(b, (a - centre) @ turn.T + centre, atol=1e-9)
    shoulders = a0[[KEYPOINT_INDEX["l_shoulder"], KEYPOINT_INDEX["r_shoulder"]]].mean(axis=0)
    assert np.linalg.norm(axis - shoulders[:2]) < 0.05
    target = np.subtract(turned.meta["target"], np.r_[axis, 0.0])
    np.testing.assert_allclose(target, turn @ np.subtract(plain.meta["target"], np.r_[axis, 0.0]))


def test_augmented_sources_are_each_trial_in_every_view_with_their_own_cache_keys(tmp_path):
    for name in ("ADL009FL1.csv", "ADL009DR2.csv", "ADL009_static.csv"):
        (tmp_path / name).write_text("")
    plain = ue_adl_sources(tmp_path, ["ADL009"])
    augmented = ue_adl_sources(tmp_path, ["ADL009"], AUGMENTED_VIEWS)
    assert len(plain) == 2 and len(augmented) == 2 * len(AUGMENTED_VIEWS)
    assert plain == [s for s in augmented if not s.mirrored and s.scale == 1.0]
    names = {s.name for s in augmented}
    assert len(names) == len(augmented) and "ADL009FL1-mirrored-x1.08" in names
    keys = {cache_key(s, FeatureConfig(), LabelConfig()) for s in augmented}
    assert len(keys) == len(augmented)
    # The temporal feature settings do not change what a table holds, nor its key.
    other = FeatureConfig(kappa0=2, kappa1=2)
    assert cache_key(plain[0], other, LabelConfig()) == cache_key(
        plain[0], FeatureConfig(), LabelConfig()
    )


def test_retimed_views_are_the_trial_at_its_own_size_at_each_tempo(tmp_path):
    (tmp_path / "ADL009FL1.csv").write_text("")
    views = retimed_views(AUGMENTED_VIEWS, (0.75, 1.33))
    assert views == [View(False, 1.0, 0.75), View(True, 1.0, 0.75), View(False, 1.0, 1.33),
                     View(True, 1.0, 1.33)]  # fmt: skip
    sources = ue_adl_sources(tmp_path, ["ADL009"], views)
    assert [s.name for s in sources][1] == "ADL009FL1-mirrored-tempo0.75"
    # A retimed copy is made from the same rendering as the trial at its own tempo.
    plain_and_mirrored = ue_adl_sources(tmp_path, ["ADL009"], AUGMENTED_VIEWS[:2])
    assert {s.rendered for s in sources} == set(plain_and_mirrored)


def test_turned_views_are_the_trial_and_its_mirror_turned_with_their_own_names(tmp_path):
    (tmp_path / "ADL009FL1.csv").write_text("")
    views = turned_views((10.0,))
    assert views == [View(False, yaw_deg=10.0), View(True, yaw_deg=10.0)]
    sources = ue_adl_sources(tmp_path, ["ADL009"], (*AUGMENTED_VIEWS, *views))
    assert [s.name for s in sources][-2:] == ["ADL009FL1-yaw10", "ADL009FL1-mirrored-yaw10"]
    keys = {cache_key(s, FeatureConfig(), LabelConfig()) for s in sources}
    assert len(keys) == len(sources)


def test_scaled_views_are_the_trial_and_its_mirror_rescaled_with_their_own_names(tmp_path):
    (tmp_path / "ADL009FL1.csv").write_text("")
    views = scaled_views((0.8, 1.2))
    assert views == [View(False, 0.8), View(True, 0.8), View(False, 1.2), View(True, 1.2)]
    sources = ue_adl_sources(tmp_path, ["ADL009"], (*AUGMENTED_VIEWS, *views))
    names = [s.name for s in sources]
    assert len(set(names)) == len(names) and names[0] == "ADL009FL1"
    keys = {cache_key(s, FeatureConfig(), LabelConfig()) for s in sources}
    assert len(keys) == len(sources)


def test_a_cache_key_follows_the_trial_file_s_content_not_its_times(tmp_path):
    trial = tmp_path / "ADL009FL1.csv"
    trial.write_text("frame,x\n0,1\n")
    (source,) = ue_adl_sources(tmp_path, ["ADL009"])
    key = cache_key(source, FeatureConfig(), LabelConfig())
    os.utime(trial, (1e9, 1e9))  # the data provided anew, as each machine gets it
    assert cache_key(source, FeatureConfig(), LabelConfig()) == key
    trial.write_text("frame,x\n0,2\n")
    assert cache_key(source, FeatureConfig(), LabelConfig()) != key


def test_drinking_is_a_motion_to_no_region():
    episode = ue_adl_episode(shared_data("ue_adl", "ADL002", "ADL002DL1.csv"))
    assert [m.region for m in episode.marks] == [-1]


def test_procedural_marks_are_the_scripts_reaches_and_idle_motions():
    episode = procedural_episode(3, 40.0)
    regions = [m.region for m in episode.marks]
    assert all(-1 <= r < 6 for r in regions) and any(r >= 0 for r in regions)
    starts = [m.start_s for m in episode.marks]
    assert starts == sorted(starts) and set(episode.hands) == set(starts)
    assert all(m.end_s is not None and m.end_s > m.start_s for m in episode.marks)
    assert np.isfinite(starts).all()
