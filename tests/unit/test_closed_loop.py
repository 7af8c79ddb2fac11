"""The closed-loop scenario runner: deterministic for a seed, and its robot-side logic."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from common.regions import box_to_spheres_distance, region_bounds
from common.robot_model import sia5d
from services.predictor.dataset import frame_table
from services.predictor.features import FeatureConfig
from services.predictor.labelling import LabelConfig
from services.predictor.predictor import Prediction
from services.predictor.training import TrainConfig, train_model
from services.robot_bridge.controller import SimulatedController
from services.robot_bridge.trajectory import default_sia5d_task
from services.safety_fis.monitor import Decision
from services.safety_fis.separation import SeparationParameters, protective_separation
from tests.reach_fixtures import synthetic_recording
from tools.scenarios import closed_loop
from tools.scenarios.closed_loop import (
    ScenarioConfig,
    ScenarioResult,
    Series,
    cycles_without_person,
    ideal_decision,
    run_scenario,
)
from tools.scenarios.report import (
    Journal,
    code_digest,
    reproduce,
    run_many,
    summarise,
    write_report,
)

SHORT = ScenarioConfig(duration_s=2.5)


def test_a_scenario_is_the_same_for_the_same_seed_and_differs_for_another():
    first, again = run_scenario(5, "fis", SHORT), run_scenario(5, "fis", SHORT)
    assert first.series.k_applied == again.series.k_applied
    assert first.series.distance == again.series.distance
    other = run_scenario(6, "fis", SHORT)
    assert other.series.distance != first.series.distance


def test_the_robot_runs_its_task_when_nobody_is_in_the_cell():
    # Before the worker appears (0.5 s) the robot is clear to move; the governor's rise
    # takes it to full speed. (Seed 7 may place a decoy 0.95 m from the robot, within nu*S
    # at full speed, where the robot runs at k 0.99 until the detector has looked: none here.)
    config = ScenarioConfig(duration_s=1.0, worker_delay_s=5.0, decoy_probability=0.0)
    result = run_scenario(7, "fis", config)
    assert result.worker_present_s == 0.0 and result.stop_time_s <= 0.1
    assert result.series.k_applied[-1] == pytest.approx(1.0)
    assert result.separation_violations == 0 and result.contacts == 0


def test_cycles_without_person_match_the_task_period():
    config = ScenarioConfig(duration_s=15.4)
    # 7.7 s per cycle at k = 1, less the loop's latency before the first override and the
    # 0.5 s rise from standstill (half of it lost).
    expected = (15.4 - 0.25 - config.latency_s) / 7.7
    assert cycles_without_person(config) == pytest.approx(expected, abs=0.002)
    assert np.isfinite(cycles_without_person())


def test_a_worker_the_detector_misses_again_and_again_is_still_a_person():
    """Seed 203: the detector misses the worker, bent over the table beside the robot, three
    checks running; the worker once stopped counting as a person and the robot touched them."""
    result = run_scenario(203, "fis")
    assert result.contacts == 0 and result.separation_violations == 0
    assert result.min_true_distance_moving_m > 0.1


def test_stop_time_on_a_fail_safe_override_is_told_apart():
    """Seed 1, constant S: a decoy 0.95 m from the robot counts as a person until the
    detector's verdict at 1.0 s; nobody else is in view then, so the lost-person hold keeps
    the robot stopped for its 1 s, and after it the worker is within S."""
    result = run_scenario(1, "constant", ScenarioConfig(duration_s=2.5))
    assert result.stop_time_s == pytest.approx(2.5)
    assert result.stop_fail_safe_s == pytest.approx(1.0, abs=0.1)


def test_the_ideal_bound_stops_on_the_true_distance_against_the_floor_of_s():
    params = SeparationParameters()
    floor = params.static_margin  # S with alpha = 0
    assert ideal_decision(None, params).k == 1.0
    assert ideal_decision(floor - 0.01, params).k == 0.0
    assert 0.0 < ideal_decision(1.5 * floor, params).k < 1.0
    assert ideal_decision(params.nu * floor + 0.01, params).k == 1.0
    assert ideal_decision(-0.02, params).distance_m == 0.0  # a contact is no distance at all


def test_the_ideal_bound_runs_a_scenario_without_perception():
    result = run_scenario(3, "ideal", ScenarioConfig(duration_s=4.0))
    assert result.mode == "ideal"
    assert result.separation_violations == 0 and result.contacts == 0
    # It decides on the simulator's truth: wherever the worker is in view, S is the floor.
    separation = np.array(result.series.separation)
    assert np.allclose(separation[np.isfinite(separation)], SeparationParameters().static_margin)


def test_stop_time_below_the_floor_of_s_is_told_apart():
    result = run_scenario(3, "ideal", ScenarioConfig(duration_s=6.0))
    # S is the floor in the ideal bound: every stop is below it, but for the two frames
    # before the first override reaches the robot (the loop's latency), which have none.
    assert result.stop_below_floor_s > 0.0
    unexplained = result.stop_time_s - result.stop_fail_safe_s - result.stop_below_floor_s
    assert unexplained == pytest.approx(2 / 30)


def test_the_truth_is_taken_at_every_control_period_and_against_the_truth_s():
    result = run_scenario(3, "ideal", ScenarioConfig(duration_s=6.0))
    # The ideal bound decides on the true distance: its margin is the true one.
    assert result.min_true_margin_m == pytest.approx(result.min_margin_m)
    assert result.max_distance_overestimate_m == pytest.approx(0.0)
    # Between frames the robot moves on (braking to a stop, too): the least true distance
    # while it moved is at most what the frames saw.
    series = result.series
    framed = [d for d, k in zip(series.true_distance, series.k_applied, strict=True)
              if k > 0 and not math.isnan(d)]  # fmt: skip
    assert result.min_true_distance_moving_m <= min(framed)
    assert result.near_stop_time_s >= result.stop_time_s


def test_perception_against_the_truth():
    result = run_scenario(3, "fis", ScenarioConfig(duration_s=6.0))
    # Perception's distance overestimates the truth at times, by less than Z_S.
    assert 0.0 < result.max_distance_overestimate_m < SeparationParameters().z_s
    assert math.isfinite(result.min_true_margin_m)
    assert result.min_true_margin_m >= result.min_margin_m - result.max_distance_overestimate_m


def test_the_floor_analysis_holds_s_at_its_floor_on_perception():
    result = run_scenario(3, "floor", ScenarioConfig(duration_s=4.0))
    assert result.mode == "floor" and result.contacts == 0
    separation = np.array(result.series.separation)
    measured = separation[np.isfinite(separation)]
    assert len(measured), "the worker is measured by perception"
    # No velocity terms: S is B + C + Z_S + Z_R, B larger only when the robot's own braking
    # travel may be: at most a stop from its top speed (1 m/s in T_S = 0.3 s, 0.15 m).
    params = SeparationParameters()
    floor, top = params.static_margin, params.static_margin - params.b + 0.15
    assert np.all(measured >= floor - 1e-12) and np.all(measured <= top + 1e-12)
    assert np.isclose(measured, floor).any() and np.isclose(measured, top).any()
    assert not np.allclose(result.series.distance, result.series.true_distance, equal_nan=True)


def _result(mode, stop_s, cycles, fail_safe_s=0.0, below_floor_s=math.nan):
    return ScenarioResult(
        seed=1, mode=mode, duration_s=16.0, min_margin_m=0.1, max_override_age_s=0.05,
        min_frame_margin_m=0.1, separation_violations=0, min_true_distance_moving_m=0.3,
        contacts=0, stop_time_s=stop_s, reduced_time_s=1.0, cycles=cycles,
        worker_present_s=15.0, series=Series(), stop_fail_safe_s=fail_safe_s,
        stop_below_floor_s=below_floor_s, min_true_margin_m=0.05, max_distance_overestimate_m=0.02,
        near_stop_time_s=stop_s + 1.0,
    )  # fmt: skip


def test_the_summary_sets_fis_and_the_ideal_bound_against_the_baseline(tmp_path):
    results = [_result("fis", 6.0, 1.0, 1.0, 4.5), _result("constant", 12.0, 0.5, 4.0),
               _result("ideal", 3.0, 1.6), _result("floor", 4.0, 1.2)]  # fmt: skip
    summary = summarise(results, ScenarioConfig())
    assert summary["modes"]["constant"]["mean_stop_fail_safe_s"] == 4.0
    assert summary["modes"]["fis"]["mean_stop_below_floor_s"] == 4.5
    assert math.isnan(summary["modes"]["constant"]["mean_stop_below_floor_s"])  # not journaled
    assert summary["fis_vs_constant"]["stop_time_reduction"] == pytest.approx(0.5)
    # On d <= S alone: 5 s against 8 s.
    assert summary["fis_vs_constant"]["stop_time_reduction_on_separation"] == pytest.approx(0.375)
    assert not summary["fis_vs_constant"]["stop_time_goal_met"]
    # Counting a crawl as stopped: 7 s against 13 s.
    assert summary["fis_vs_constant"]["near_stop_time_reduction"] == pytest.approx(6 / 13)
    assert summary["modes"]["fis"]["min_true_margin_m"] == 0.05
    assert summary["ideal_vs_constant"]["stop_time_reduction"] == pytest.approx(0.75)
    assert summary["ideal_vs_constant"]["stop_time_goal_met"]
    free = summary["cycles_without_person"]
    assert summary["ideal_vs_constant"]["ideal_cycle_time_ratio"] == pytest.approx(free / 1.6)
    assert summary["floor_vs_constant"]["stop_time_reduction"] == pytest.approx(2 / 3)
    assert summary["floor_vs_constant"]["floor_cycle_time_ratio"] == pytest.approx(free / 1.2)
    write_report(results, summary, tmp_path, ScenarioConfig(duration_s=0.5))
    report = (tmp_path / "report.md").read_text()
    assert "ideal bound" in report and "floor analysis" in report
    # The goal allows 40 % of constant S's 12 s; 4.5 s of the FIS's 6 s were below the floor.
    assert "4.50 s were on a distance below S's floor" in report and "allows 4.80 s" in report
    assert (tmp_path / "fig17_separation_fis.png").exists()  # its series run anew


@pytest.mark.parametrize(
    ("modes", "figures"),
    [(("fis",), {"fig15_alpha_temperature.png", "fig17_separation_fis.png"}),
     (("constant",), set())],
)  # fmt: skip
def test_a_report_of_one_mode_writes_and_names_only_the_figures_it_can(tmp_path, modes, figures):
    results = [_result(mode, 6.0, 1.0) for mode in modes]
    written = write_report(results, summarise(results, ScenarioConfig()), tmp_path,
                           ScenarioConfig(duration_s=0.5))  # fmt: skip
    assert {p.name for p in written} == {"summary.json", "report.md", *figures}
    assert {p.name for p in tmp_path.iterdir()} == {p.name for p in written}


def test_a_journal_keeps_finished_runs_and_a_later_run_takes_them_up(tmp_path):
    config = ScenarioConfig(duration_s=0.5)
    journal = Journal(tmp_path / "runs.jsonl", config)
    first = run_many([4, 5], ("fis",), config, journal=journal)
    assert len(journal.path.read_text().splitlines()) == 2
    with journal.path.open("a") as file:
        file.write('{"code": "cut sh')  # the last line of a run that was stopped
    again = run_many([4, 5], ("fis",), config, journal=Journal(journal.path, config))
    assert [r.stop_time_s for r in again] == [r.stop_time_s for r in first]
    assert [r.series.t for r in again] == [[], []], "taken from the journal, not run"
    other = ScenarioConfig(duration_s=0.4)  # other settings: nothing is taken up
    assert run_many([4], ("fis",), other, journal=Journal(journal.path, other))[0].series.t
    assert Journal(journal.path, config, fresh=True).done() == {}


def test_journaled_runs_of_other_code_are_run_again_and_compared(tmp_path):
    config = ScenarioConfig(duration_s=0.5)
    journal = Journal(tmp_path / "runs.jsonl", config)
    run_many([4, 5], ("fis",), config, journal=journal)
    lines = journal.path.read_text().splitlines()
    # Another code digest on both; a metric of seed 5 not what this code computes.
    entries = [json.loads(line) for line in lines]
    for entry in entries:
        entry["code"] = "0123456789abcdef"
    entries[1]["result"]["stop_time_s"] += 0.1
    # Another machine rounding the last digits otherwise: the same run.
    entries[0]["result"]["cycles"] *= 1 + 1e-15
    del entries[0]["result"]["stop_fail_safe_s"]  # journaled before it was measured
    del entries[1]["result"]["stop_below_floor_s"]  # and this one too
    journal.path.write_text("".join(json.dumps(e) + "\n" for e in entries))
    assert journal.done() == {}, "other code: not taken up"
    runs = {r.seed: r for r in reproduce(journal, 5)}
    assert set(runs) == {4, 5} and runs[4].journal_code == "0123456789abcdef"
    assert runs[4].differences == {} and set(runs[4].rounding) == {"cycles"}
    assert set(runs[5].differences) == {"stop_time_s"} and runs[5].rounding == {}


def test_the_code_digest_covers_what_a_scenario_runs_and_not_the_predictor(tmp_path):
    for name in ("services/safety_fis/monitor.py", "services/predictor/forest.py",
                 "tools/simcell.py", "tools/reach_data/simulate.py"):  # fmt: skip
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x = 1\n")
    before = code_digest(tmp_path)
    (tmp_path / "services/predictor/forest.py").write_text("x = 2\n")
    (tmp_path / "tools/reach_data/simulate.py").write_text("x = 2\n")
    assert code_digest(tmp_path) == before
    (tmp_path / "tools/simcell.py").write_text("x = 2\n")
    simcell_changed = code_digest(tmp_path)
    assert simcell_changed != before
    (tmp_path / "services/safety_fis/monitor.py").write_text("x = 2\n")
    assert code_digest(tmp_path) != simcell_changed


class _AlwaysReaching:
    """Stands in for the region predictor: a reach into `region` predicted at every frame
    with the worker in view ("no region" without), so that what is under test is how the
    loop takes a prediction, not a model."""

    def __init__(self, region: int) -> None:
        self.region = region
        self.stamps: list[float] = []

    def update(self, stamp_s, points, robot_spheres=None) -> Prediction:
        self.stamps.append(stamp_s)
        region = self.region if len(points) else -1
        labels, probabilities = (-1, self.region), np.array([0.0, 1.0])
        return Prediction(stamp_s, labels, probabilities, region, region)


class _Counting:
    """The real predictor, counting the predictions it makes."""

    def __init__(self, predictor) -> None:
        self.predictor, self.made = predictor, 0

    def update(self, stamp_s, points, robot_spheres=None):
        prediction = self.predictor.update(stamp_s, points, robot_spheres)
        self.made += prediction is not None
        return prediction


def _region_nearest_the_robot() -> int:
    model = sia5d()
    q, _ = SimulatedController(model, default_sia5d_task(model)).read_joint_state()
    centres, radii, _ = model.link_spheres(q)
    spheres = np.column_stack([centres, radii])
    lower, upper = region_bounds()
    gaps = [box_to_spheres_distance(lower[i], upper[i], spheres) for i in range(len(lower))]
    return int(np.argmin(gaps))


def test_a_predicted_reach_into_the_robots_way_slows_it_before_the_hand_is_there(monkeypatch):
    predictors = []

    def stand_in(path):
        predictors.append(_AlwaysReaching(_region_nearest_the_robot()))
        return predictors[-1]

    monkeypatch.setattr(closed_loop, "reach_predictor", stand_in)
    config = ScenarioConfig(duration_s=4.0, predictor_model="stand-in")
    predicted, fis = run_scenario(3, "predict", config), run_scenario(3, "fis", config)
    assert predicted.mode == "predict" and math.isnan(fis.prediction_slowed_s)
    assert predicted.prediction_slowed_s > 0.5
    assert predicted.cycles < fis.cycles
    assert predicted.separation_violations == 0 and predicted.contacts == 0
    # Until the first frame a prediction lowered k the two runs are the same run: with
    # nobody in view the stand-in predicts no region, and the monitor is the FIS's.
    decided = np.array(predicted.series.k_decided) < np.array(fis.series.k_decided)
    first = int(np.argmax(decided))
    assert decided.any() and first > 0.5 * config.frame_rate_hz
    assert predicted.series.distance[:first] == fis.series.distance[:first]
    # It is slower before the hand could be there: the distance still above S then.
    assert predicted.series.distance[first] > predicted.series.separation[first]
    # A frame is decided with the prediction of the frame before (as the safety FIS has it).
    assert predictors[0].stamps[0] == 0.0 and len(predictors[0].stamps) == len(fis.series.t)


@pytest.fixture(scope="module")
def small_region_model(tmp_path_factory):
    features, labelling = FeatureConfig(), LabelConfig()
    tables = [frame_table(synthetic_recording(s, 20.0, vary_body=False, reach_probability=0.95),
                          features, labelling) for s in range(4)]  # fmt: skip
    config = TrainConfig(trees=10, test_fraction=0.0, jobs=1)
    model, _ = train_model(tables, features, labelling, config, folds=[i % 2 for i in range(4)])
    return model.save(tmp_path_factory.mktemp("model") / "region_model.npz")


def test_the_predict_mode_runs_the_predictor_on_a_region_model(small_region_model, monkeypatch):
    counted = []

    def counting(path):
        counted.append(_Counting(real_predictor(path)))
        return counted[-1]

    real_predictor = closed_loop.reach_predictor
    monkeypatch.setattr(closed_loop, "reach_predictor", counting)
    config = ScenarioConfig(duration_s=2.5, predictor_model=str(small_region_model))
    result = run_scenario(3, "predict", config)
    assert result.mode == "predict" and result.separation_violations == 0
    assert 0.0 <= result.prediction_slowed_s <= 2.5
    # Once F(t) has its history (it reaches 18 frames back), every frame is predicted on.
    assert counted[0].made >= 2.5 * config.frame_rate_hz - 18
    with pytest.raises(ValueError, match="default-model"):
        run_scenario(3, "predict", ScenarioConfig(duration_s=0.5))


def test_predict_runs_are_stamped_with_the_predictor_and_its_model(tmp_path):
    for name in ("services/safety_fis/monitor.py", "services/predictor/forest.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x = 1\n")
    model = tmp_path / "model.npz"
    model.write_bytes(b"model 1")
    with_model = code_digest(tmp_path, predictor_model=model)
    assert with_model != code_digest(tmp_path)
    (tmp_path / "services/predictor/forest.py").write_text("x = 2\n")
    assert code_digest(tmp_path, predictor_model=model) != with_model
    forest_changed = code_digest(tmp_path, predictor_model=model)
    model.write_bytes(b"model 2")
    assert code_digest(tmp_path, predictor_model=model) != forest_changed


def test_other_modes_runs_are_taken_up_whichever_model_is_named(tmp_path):
    config = ScenarioConfig(duration_s=0.5)
    journal = Journal(tmp_path / "runs.jsonl", config)
    run_many([4], ("fis",), config, journal=journal)
    model = tmp_path / "model.npz"
    model.write_bytes(b"a model")
    named = ScenarioConfig(duration_s=0.5, predictor_model=str(model))
    assert set(Journal(journal.path, named).done()) == {(4, "fis")}
    assert Journal(journal.path, named).code("predict") != journal.code("fis")
    # A predict run in the journal, opened without its model: not taken up, no error.
    entry = json.loads(journal.path.read_text().splitlines()[0])
    entry["result"]["mode"] = "predict"
    with journal.path.open("a") as file:
        file.write(json.dumps(entry) + "\n")
    unnamed = Journal(journal.path, config)
    assert unnamed.code("predict") is None and set(unnamed.done()) == {(4, "fis")}
    assert set(unnamed.entries()) == {(4, "fis"), (4, "predict")}


def test_a_predicted_reach_with_nobody_in_view_has_no_d_minus_s_to_check():
    """Judged by an earlier sighting's S, it has S but no measured distance; the runner
    took d - S of it and raised, which would have ended a whole batch."""
    terms = protective_separation(1.0, 0.2, 1.0, SeparationParameters())
    seen = Decision(0.4, "fis", "slowing", terms, 0.9, 0.01)
    assert closed_loop.measured_margin(seen) == pytest.approx(0.9 - terms.s)
    judged_by_before = replace(seen, distance_m=None, predicted_reach=True)
    assert closed_loop.measured_margin(judged_by_before) == math.inf
    nobody = Decision(1.0, "fis", "no person in view", None, None, 0.0)
    assert closed_loop.measured_margin(nobody) == math.inf
