"""Benchmark of the capture-to-override latency with every service as its own process.

Starts the cell as the demo does (router with authentication, simulator in realtime with 2
depth + 1 thermal camera at 30 Hz, sensor fusion, safety FIS, robot bridge; each its own
process), listens for --duration seconds and prints p50/p99 per hop, from the stamps the
messages carry (one machine, one clock):

- capture -> frames sent (the simulated cameras: render, encode, send through the router;
  timed by the arrival here of the simulator's truth message, sent right after the frames);
- frames sent -> closest published (sensor fusion: people and the closest pair out);
- closest published -> override published (safety FIS);
- override published -> applied (robot bridge, at its next 125 Hz control period);
- frames sent -> applied: what the services downstream of the cameras add;
- capture -> override published;
- capture -> applied, end to end (the override in force at the robot: the latency that
  counts, DESIGN.md), against the goal of 10 ms p99.

Only overrides made on a measurement count (a fail-safe stop is stamped when it is made).

The capture stamp is the instant of the simulated world the frames show (taken before they
are rendered), so the end-to-end figure includes the simulator's rendering. It also prints
each process's share of a core over the measurement (the cell runs on 2 cores), the p50/p99
of each service's unit of work from its status (since it started), and what the
safety FIS and the robot bridge counted: their decisions by mode, and the control periods
the bridge held the robot because the measurement in force was older than its T_R.

The services start with the environment as users start them (the thread variables
`one_core.py` sets for this process are taken out), so each limits numpy's native pools
itself (`compute_threads`, 1 by default); `HRC_COMPUTE_THREADS=2` shows what numpy's
default of a thread per core costs.

    python benchmarks/bench_latency.py --duration 30
"""

from __future__ import annotations

import one_core  # first: the repository importable

# isort: split

import argparse
import itertools
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from common import keys
from common.codec import CodecError, decode
from common.messages import ClosestPoints, RobotState, SimTruth, SpeedOverride
from common.runtime import query_status
from launcher.demo import observer_session, start_cell, wait_alive
from launcher.supervisor import implemented_services

GOAL_P99_MS = 10.0
WARM_UP_S = 5.0  # the background capture and the first frames are not the steady state


class Stamps:
    """Publication stamps per capture stamp, for each hop's message."""

    def __init__(self) -> None:
        self.frames: dict[int, int] = {}
        self.closest: dict[int, int] = {}
        self.override: dict[int, int] = {}
        self.applied: dict[int, int] = {}
        self._lock = threading.Lock()

    def on_truth(self, sample) -> None:
        arrived_ns = time.time_ns()
        message = _decode(SimTruth, sample)
        if message is not None:
            with self._lock:
                self.frames.setdefault(message.source_stamp_ns, arrived_ns)

    def on_closest(self, sample) -> None:
        message = _decode(ClosestPoints, sample)
        if message is not None:
            with self._lock:
                self.closest.setdefault(message.source_stamp_ns, message.stamp_ns)

    def on_override(self, sample) -> None:
        message = _decode(SpeedOverride, sample)
        if message is not None and message.mode != "fail_safe":
            with self._lock:
                self.override.setdefault(message.source_stamp_ns, message.stamp_ns)

    def on_state(self, sample) -> None:
        message = _decode(RobotState, sample)
        if message is not None and message.override_source_stamp_ns is not None:
            with self._lock:
                self.applied.setdefault(message.override_source_stamp_ns, message.stamp_ns)


def _decode(model, sample):
    try:
        return decode(model, sample.payload.to_bytes())
    except CodecError:
        return None


# Each message's stamp along the loop, in order; a hop is the time between two neighbours.
STAGES = ("capture", "frames sent", "closest published", "override published", "applied")


def _hops(stamps: Stamps, start_ns: int, end_ns: int) -> dict[str, list[float]]:
    """Each hop's times of the frame sets captured in [start_ns, end_ns)."""
    links = [f"{a} -> {b}" for a, b in itertools.pairwise(STAGES)]
    hops: dict[str, list[float]] = {link: [] for link in links}
    hops["frames sent -> applied"] = []
    hops["capture -> override published"] = []
    hops["capture -> applied (end to end)"] = []
    # Overrides made on a measurement only: a fail-safe stop's source is its decision time.
    made = [c for c in stamps.applied if start_ns <= c < end_ns and c in stamps.override]
    for capture in sorted(made):
        times = (capture, stamps.frames.get(capture), stamps.closest.get(capture),
                 stamps.override.get(capture), stamps.applied[capture])  # fmt: skip
        for link, (t_a, t_b) in zip(links, itertools.pairwise(times), strict=True):
            if t_a is not None and t_b is not None:
                hops[link].append((t_b - t_a) / 1e6)
        if times[1] is not None:
            hops["frames sent -> applied"].append((times[-1] - times[1]) / 1e6)
        if times[3] is not None:
            hops["capture -> override published"].append((times[3] - capture) / 1e6)
        hops["capture -> applied (end to end)"].append((times[-1] - capture) / 1e6)
    return hops


def _cpu_s(pid: int) -> float:
    """User and system CPU seconds of a process so far (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _row(name: str, values_ms: list[float]) -> str:
    if not values_ms:
        return f"  {name:<40} no samples"
    v = np.array(values_ms)
    return (f"  {name:<40} p50 {np.percentile(v, 50):6.1f}  p99 {np.percentile(v, 99):6.1f}"
            f"  max {v.max():6.1f} ms  ({len(v)} samples)")  # fmt: skip


def _work_times(status) -> str:
    if status is None or status.processing_ms_p50 is None:
        return ""
    return f"   work p50 {status.processing_ms_p50:5.2f}  p99 {status.processing_ms_p99:5.2f} ms"


SAFETY_COUNTERS = ("decisions.", "stops", "decision_errors", "measurement_expired_periods",
                   "overrides_rejected", "step_errors")  # fmt: skip


def _print_safety_counters(statuses) -> None:
    """What the FIS and the bridge counted since they started (warm-up included)."""
    print("safety counters since start (warm-up included):")
    for status in statuses:
        if status.service not in ("safety_fis", "robot_bridge"):
            continue
        counted = {k: v for k, v in sorted(status.counters.items())
                   if k.startswith(SAFETY_COUNTERS)}  # fmt: skip
        if status.service == "robot_bridge":
            counted.setdefault("measurement_expired_periods", 0)
        shown = ", ".join(f"{k} {v}" for k, v in counted.items()) or "none"
        print(f"  {status.service:<16} {shown}")


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--duration", type=float, default=30.0, help="seconds measured")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    cell = "cell1"
    services = implemented_services()
    for variable in one_core.SET_HERE:
        # The services start as users start them: each sets its own pools (compute_threads).
        os.environ.pop(variable)
    processes = ("router", *services)
    with tempfile.TemporaryDirectory() as scratch:
        supervisor, endpoint, credentials = start_cell(Path(scratch), cell, args.seed, True)
        try:
            session = observer_session(endpoint, credentials)
            if wait_alive(session, services, 60.0, supervisor) != set(services):
                print("not every service came up", file=sys.stderr)
                return 1
            stamps = Stamps()
            subscribers = [
                session.declare_subscriber(keys.truth(cell), stamps.on_truth),
                session.declare_subscriber(keys.closest(cell), stamps.on_closest),
                session.declare_subscriber(keys.override(cell), stamps.on_override),
                session.declare_subscriber(keys.robot_state(cell), stamps.on_state),
            ]
            time.sleep(WARM_UP_S)
            pids = {name: supervisor.pid(name) for name in processes}
            cpu_start = {name: _cpu_s(pid) for name, pid in pids.items()}
            start_ns = time.time_ns()
            time.sleep(args.duration)
            end_ns = time.time_ns()
            elapsed_s = (end_ns - start_ns) / 1e9
            cpu = {name: (_cpu_s(pid) - cpu_start[name]) / elapsed_s for name, pid in pids.items()}
            statuses = query_status(session, cell)
            for subscriber in subscribers:
                subscriber.undeclare()
            session.close()
        finally:
            supervisor.stop()
    hops = _hops(stamps, start_ns, end_ns)
    total = hops["capture -> applied (end to end)"]
    print(f"{len(total)} frame sets with an applied override over {elapsed_s:.0f} s "
          f"({len(total) / elapsed_s:.1f} Hz; every service its own process, realtime, "
          f"2 depth + 1 thermal at 30 Hz)")  # fmt: skip
    for name, values in hops.items():
        print(_row(name, values))
    print(
        f"share of one core over the measurement (the machine has {os.cpu_count()}), "
        "and the services' units of work (a frame set, a control period):"
    )
    work = {status.service: status for status in statuses}
    for name, share in cpu.items():
        print(f"  {name:<16} {100 * share:5.1f} %{_work_times(work.get(name))}")
    print(f"  {'all':<16} {100 * sum(cpu.values()):5.1f} %")
    _print_safety_counters(statuses)
    if total:
        p99 = float(np.percentile(total, 99))
        print(f"goal {GOAL_P99_MS} ms p99 capture -> applied: ratio {GOAL_P99_MS / p99:.2f} "
              f"({'met' if p99 <= GOAL_P99_MS else 'NOT met'})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
