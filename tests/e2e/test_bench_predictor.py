"""The predictor benchmark runs end to end on a small synthetic forest and checks its numbers."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.e2e
SCRIPT = REPO / "benchmarks" / "bench_predictor.py"


def _bench(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def test_a_small_forest_is_timed_and_matches_sklearn():
    small = {"--trees": 4, "--features": 100, "--samples": 300, "--test-samples": 40,
             "--repeats": 50, "--sklearn-repeats": 5}  # fmt: skip
    result = _bench(*(str(part) for option in small.items() for part in option))
    assert result.returncode == 0, result.stderr
    assert "identical to sklearn: yes" in result.stdout
    assert "leaves of at least 5" in result.stdout
    assert "x faster in this run" in result.stdout


def test_a_missing_database_folder_is_a_usage_error(tmp_path):
    result = _bench("--ue-adl", str(tmp_path / "absent"))
    assert result.returncode == 2
    assert "no such folder" in result.stderr
