"""The closed-loop proof in CI: 50 randomised lockstep scenarios, the whole pipeline in process,
the FIS mode and the constant-S baseline on the same seeds (DESIGN.md invariant 3)."""

from __future__ import annotations

import os

import pytest

from services.safety_fis.separation import SeparationParameters
from tools.scenarios.closed_loop import ScenarioConfig
from tools.scenarios.report import run_many, summarise

SEEDS = range(1, 51)


@pytest.mark.timeout(3000)
def test_fifty_scenarios_keep_the_separation_and_never_touch():
    config = ScenarioConfig()
    results = run_many(SEEDS, ("fis", "constant"), config, jobs=min(os.cpu_count() or 1, 2))
    summary = summarise(results, config)
    for mode, m in summary["modes"].items():
        assert m["runs"] == len(SEEDS)
        assert m["separation_violations"] == 0, (mode, m)
        assert m["contacts"] == 0, (mode, m)
        assert m["min_true_distance_moving_m"] > 0.0, (mode, m)  # never a contact
        assert m["max_override_age_s"] <= 0.15 + 1 / config.control_rate_hz, (mode, m)
        # Against the truth where it matters (the override the robot moves on), perception's
        # error stays within the intrusion distance C, the term of S for what it misses of a
        # thin object: at seed 6 the screwdriver's shaft, 0.273 m from the robot while the
        # body was 0.456 m, went unseen (perception read 0.469 m) as the robot crawled at
        # k 0.002 (-0.165 m).
        assert m["min_true_margin_m"] >= -SeparationParameters().c, (mode, m)
    # The FIS stops the robot less than the constant baseline on the same scenarios.
    assert summary["fis_vs_constant"]["stop_time_reduction"] > 0.2, summary["fis_vs_constant"]
