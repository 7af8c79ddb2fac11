"""The launcher: supervised processes restart after a crash; the demo ends cleanly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from common import keys
from launcher.demo import observer_session, start_cell
from launcher.supervisor import implemented_services
from tests.conftest import REPO, interrupt_when, wait_for

pytestmark = pytest.mark.e2e


def _alive(session, service: str) -> set[str]:
    replies = session.liveliness().get(keys.alive_of_service("sup", service), timeout=1)
    return {str(r.ok.key_expr) for r in replies if r.ok is not None}


def test_a_crashed_service_is_restarted(tmp_path):
    supervisor, endpoint, credentials = start_cell(tmp_path, "sup", seed=1, auth=True)
    try:
        session = observer_session(endpoint, credentials)
        first = wait_for(lambda: _alive(session, "robot_bridge"), 60, "robot bridge alive")
        os.kill(supervisor.pid("robot_bridge"), signal.SIGKILL)

        def restarted() -> bool:
            supervisor.poll()
            alive = _alive(session, "robot_bridge")
            return bool(alive) and alive != first

        wait_for(restarted, 60, "restart")
        assert supervisor.restarts["robot_bridge"] == 1
        session.close()
    finally:
        codes = supervisor.stop()
    assert codes["robot_bridge"] == 0 and codes["router"] == 0


def _processes_of_group(pgid: int) -> list[int]:
    result = subprocess.run(["ps", "-o", "pid=", "-g", str(pgid)], capture_output=True, text=True)
    return [int(p) for p in result.stdout.split()]


def _long_demo(out) -> subprocess.Popen:
    """A demo running for 10 minutes (until the test's Ctrl-C), in its own process group."""
    argv = [sys.executable, "-m", "launcher", "demo", "--duration", "600", "--out", str(out)]
    return subprocess.Popen(argv, cwd=REPO, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip


def test_demo_runs_writes_its_summary_and_stops_on_ctrl_c(tmp_path):
    out = tmp_path / "demo"
    demo = _long_demo(out)
    logs = [out / "logs" / f"{s}.log" for s in implemented_services()]
    # Until a process has its handlers (its first ~0.1 s) a signal simply kills it.
    output, _ = interrupt_when(
        demo, lambda: all(p.exists() and "up on cell" in p.read_text() for p in logs), 60,
        "services up",
    )  # fmt: skip
    text = output.decode(errors="replace")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]
    assert "Demo summary" in text and "Not built yet" not in text and "Region predictions" in text
    wait_for(lambda: _processes_of_group(demo.pid) == [], 10, "every process gone")


def test_short_demo_end_to_end(tmp_path):
    out = tmp_path / "demo"
    argv = [sys.executable, "-m", "launcher", "demo", "--duration", "4", "--out", str(out)]
    result = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["services_running"]) == {
        "robot_bridge",
        "workcell_sim",
        "sensor_fusion",
        "safety_fis",
        "predictor",
    }
    streams = summary["received_by_observer"]
    assert streams["hrc/cell1/sensors/kinect/depth"]["received"] > 30
    assert streams["robot/state"]["rate_hz"] > 60  # 125 Hz nominal; loose for a loaded CI
    assert "Applied k over time" in result.stdout and "Published by workcell_sim" in result.stdout
    assert streams["safety/override"]["received"] > 10, "the safety FIS feeds the watchdog"
    assert "Published by safety_fis" in result.stdout
    assert (out / "timeline.png").exists() and (out / "kinect_depth.png").exists()


def test_ctrl_c_while_the_cell_starts_stops_it_without_the_simulator(tmp_path):
    out = tmp_path / "demo"
    demo = _long_demo(out)
    # The simulator waits for sensor fusion, which takes seconds to load its libraries.
    interrupt_when(demo, lambda: (out / "logs" / "sensor_fusion.log").exists(), 60,
                   "fusion starting")  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and demo.returncode == 1
    assert not (out / "logs" / "workcell_sim.log").exists()
    wait_for(lambda: _processes_of_group(demo.pid) == [], 10, "every process gone")
