"""The closed-loop scenario runner: deterministic for a seed, and its robot-side logic."""

import numpy as np
import pytest

from tools.scenarios.closed_loop import ScenarioConfig, cycles_without_person, run_scenario

SHORT = ScenarioConfig(duration_s=2.5)


def test_a_scenario_is_the_same_for_the_same_seed_and_differs_for_another():
    first, again = run_scenario(5, "fis", SHORT), run_scenario(5, "fis", SHORT)
    assert first.series.k_applied == again.series.k_applied
    assert first.series.distance == again.series.distance
    other = run_scenario(6, "fis", SHORT)
    assert other.series.distance != first.series.distance


def test_the_robot_runs_its_task_when_nobody_is_in_the_cell():
    # Before the worker appears (0.5 s) the robot is clear to move; the governor's rise
    # takes it to full speed.
    result = run_scenario(7, "fis", ScenarioConfig(duration_s=1.0, worker_delay_s=5.0))
    assert result.worker_present_s == 0.0 and result.stop_time_s <= 0.1
    assert result.series.k_applied[-1] == pytest.approx(1.0)
    assert result.separation_violations == 0 and result.contacts == 0


def test_cycles_without_person_match_the_task_period():
    config = ScenarioConfig(duration_s=15.4)
    # 7.7 s per cycle at k = 1, less the 0.5 s rise from standstill (half of it lost).
    assert cycles_without_person(config) == pytest.approx((15.4 - 0.25) / 7.7, abs=0.01)
    assert np.isfinite(cycles_without_person())


def test_a_worker_the_detector_misses_again_and_again_is_still_a_person():
    """Seed 203: the detector misses the worker, bent over the table beside the robot, three
    checks running; the worker once stopped counting as a person and the robot touched them."""
    result = run_scenario(203, "fis")
    assert result.contacts == 0 and result.separation_violations == 0
    assert result.min_true_distance_moving_m > 0.1
