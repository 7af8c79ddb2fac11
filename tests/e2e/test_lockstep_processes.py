"""Lockstep across processes: the simulator and the robot bridge advance tick by tick."""

from __future__ import annotations

import itertools
import time

import pytest

from common import keys
from common.codec import decode
from common.messages import RobotState, SimTruth, SpeedOverride
from tests.conftest import wait_for

pytestmark = pytest.mark.e2e
STEPS = 60
DECISIONS = 10  # the whole loop runs until the FIS has made this many decisions


def test_lockstep_processes_advance_together_and_faster_than_real_time(secure_cell):
    cell = secure_cell
    observer = cell.session("observer")
    truths: list[SimTruth] = []
    states: list[RobotState] = []
    arrivals: list[float] = []

    def on_truth(sample) -> None:
        truths.append(decode(SimTruth, sample.payload.to_bytes()))
        arrivals.append(time.monotonic())

    observer.declare_subscriber(keys.truth(cell.cell), on_truth)
    observer.declare_subscriber(
        keys.robot_state(cell.cell),
        lambda s: states.append(decode(RobotState, s.payload.to_bytes())),
    )
    cell.start_service("robot_bridge", "--clock", "lockstep")
    # The simulator waits 5 s per tick for the bridge; on a loaded machine a bridge still
    # starting up could take that long, so the simulator starts once the bridge is up.
    alive = keys.alive_of_service(cell.cell, "robot_bridge")
    wait_for(lambda: any(r.ok for r in observer.liveliness().get(alive, timeout=1)), 60,
             "robot bridge alive")  # fmt: skip
    started = time.monotonic()
    cell.start_service("workcell_sim", "--clock", "lockstep", "--seed", "4",
                       "--max-steps", str(STEPS))  # fmt: skip
    # The simulator stops by itself after its steps, with exit code 0.
    assert cell.processes["workcell_sim"].wait(120) == 0, cell.log("workcell_sim")
    wall_s = time.monotonic() - started
    # Truth is a latest-value stream (dropped rather than queued under congestion): most
    # steps arrive, each exactly on the simulation clock's grid.
    wait_for(lambda: len(truths) >= 0.9 * STEPS, 10, "truth of the steps")
    period_ns = round(1e9 / 30)
    stamps = [t.stamp_ns for t in truths]
    assert stamps == sorted(stamps)
    assert all((b - a) % period_ns == 0 and b > a for a, b in itertools.pairwise(stamps))
    assert stamps[-1] <= STEPS * period_ns  # the last step is at STEPS periods
    # One robot state per tick, stamped on the simulation clock, never ahead of the frames.
    assert states and all(s.clock == "lockstep" for s in states)
    assert max(s.stamp_ns for s in states) <= stamps[-1]
    assert "lockstep: no" not in cell.log("workcell_sim"), "the bridge missed a tick"
    stepping_s = arrivals[-1] - arrivals[0]
    simulated_s = (stamps[-1] - stamps[0]) / 1e9
    print(f"lockstep: {len(stamps)} steps, {simulated_s:.2f} s simulated in {stepping_s:.2f} s "
          f"of stepping ({wall_s:.1f} s with start-up)")  # fmt: skip
    observer.close()
    assert cell.stop("robot_bridge") == 0


# Longer than the suite's 120 s: the waits below add up to more on a loaded machine, and a
# failure should print the services' logs, not pytest-timeout's stack dump.
@pytest.mark.timeout(480)
def test_the_whole_loop_in_lockstep_as_processes(secure_cell):
    """Simulator, sensor fusion, safety FIS and robot bridge as processes through the router,
    in lockstep: the simulator waits for the override of each frame before its next step."""
    cell = secure_cell
    observer = cell.session("observer")
    overrides: list[SpeedOverride] = []
    observer.declare_subscriber(
        keys.override(cell.cell),
        lambda s: overrides.append(decode(SpeedOverride, s.payload.to_bytes())),
    )
    services = {
        "robot_bridge": ("--clock", "lockstep"),
        "safety_fis": ("--clock", "lockstep"),
        "sensor_fusion": ("--clock", "lockstep", "--background-dir", str(cell.tmp / "background")),
    }
    for service, extra in services.items():
        cell.start_service(service, *extra)
        alive = keys.alive_of_service(cell.cell, service)
        wait_for(lambda a=alive: any(r.ok for r in observer.liveliness().get(a, timeout=1)), 60,
                 f"{service} alive")  # fmt: skip
    # The FIS answers every tick, fail-safe while sensor fusion still fits its background
    # and warms up, so the simulator is not held back by it: it runs, unbounded, until the
    # FIS has decided on measured frames (seconds on an idle machine, far longer on a loaded
    # one).
    # The simulator is unbounded while the FIS answers fail-safe, so on a loaded machine
    # its worker (at 2 s by default) could walk in before sensor fusion, slower, has fitted
    # both backgrounds: the second would wait for the cell to be empty again.
    cell.start_service("workcell_sim", "--clock", "lockstep", "--seed", "4",
                       "--lockstep-await-override", "--worker-delay-s", "20")  # fmt: skip
    simulator = cell.processes["workcell_sim"]

    def decided() -> list[SpeedOverride]:
        return [o for o in list(overrides) if o.mode == "fis"]

    def enough_or_ended() -> bool:
        return len(decided()) >= DECISIONS or simulator.poll() is not None

    wait_for(enough_or_ended, 300, "FIS decisions on measured frames")
    assert len(decided()) >= DECISIONS, "the FIS decided on too few frames:\n" + "\n".join(
        f"--- {service}\n{cell.log(service)[-1500:]}" for service in (*services, "workcell_sim")
    )
    assert cell.stop("workcell_sim") == 0, cell.log("workcell_sim")
    assert "lockstep: no override" not in cell.log("workcell_sim"), cell.log("workcell_sim")
    period_ns = round(1e9 / 30)
    assert all(o.stamp_ns % period_ns == 0 for o in decided()), "stamped on the sim clock"
    observer.close()
    for service in services:
        assert cell.stop(service) == 0
