"""The tracking-lag benchmark runs end to end on a few recorded and simulated reaches."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import REPO, shared_data

pytestmark = pytest.mark.e2e
SCRIPT = REPO / "benchmarks" / "bench_tracking_lag.py"


def _bench(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=300)  # fmt: skip


def _row(block: str, tracker: str) -> list[float]:
    line = next(line for line in block.splitlines() if line.split()[:1] == [tracker])
    return [float(cell) for cell in line.split()[1:]]


def test_constant_acceleration_lags_a_recorded_reach_less_than_constant_velocity():
    root = shared_data("ue_adl")
    result = _bench("--ue-adl", str(root), "--tasks", "F", "--episodes", "1",
                    "--trackers", "velocity:3,acceleration:50")  # fmt: skip
    assert result.returncode == 0, result.stderr
    recorded, simulated = result.stdout.split("\nrecorded: ")[1].split("\nsimulated: ")
    frames, _, p99, worst, *_ = _row(recorded, "velocity:3")
    assert frames > 100
    assert (
        _row(recorded, "acceleration:50")[3] < worst and _row(recorded, "acceleration:50")[2] < p99
    )
    assert _row(simulated, "velocity:3")[0] > 20  # frames on the reaching hand


def test_a_malformed_tracker_is_a_usage_error():
    result = _bench("--trackers", "velocity")
    assert result.returncode == 2 and "velocity:<accel_sigma>" in result.stderr
