"""Only the safety FIS identity can command the robot (DESIGN.md invariant 4), end to end.

A router with authentication and access control, the robot bridge as its own process, and
test sessions of several identities trying to put on the override key.
"""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from common import keys
from common.codec import decode, encode
from common.messages import RobotState, SpeedOverride
from tests.conftest import wait_for

pytestmark = pytest.mark.e2e


def _override(cell: str, seq: int, k: float, stamp_ns: int | None = None) -> bytes:
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    return encode(SpeedOverride(
        cell=cell, seq=seq, stamp_ns=stamp, source_stamp_ns=stamp, k=k, separation_m=1.0,
        warning_m=2.0, distance_m=3.0, alpha=1.0, v_h=1.6, v_r=0.5, t_r=0.1, t_s=0.3, b=0.07,
        c=0.2, z_s=0.1, z_r=0.02, mode="constant",
    ))  # fmt: skip


class StateProbe:
    def __init__(self, session: zenoh.Session, cell: str) -> None:
        self.states: list[RobotState] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.robot_state(cell), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.states.append(decode(RobotState, sample.payload.to_bytes()))

    def latest(self) -> RobotState | None:
        with self._lock:
            return self.states[-1] if self.states else None

    def since(self, t_ns: int) -> list[RobotState]:
        with self._lock:
            return [s for s in self.states if s.stamp_ns >= t_ns]


def _flood(session: zenoh.Session, key: str, cell: str, count: int = 25) -> None:
    publisher = session.declare_publisher(key)
    for seq in range(1, count + 1):
        publisher.put(_override(cell, seq, 1.0))
        time.sleep(0.01)
    publisher.undeclare()


def test_only_the_safety_identity_reaches_the_robot(secure_cell):
    cell = secure_cell
    cell.start_service("robot_bridge")
    observer = cell.session("observer")
    probe = StateProbe(observer, cell.cell)
    wait_for(probe.latest, 30, "robot state through the router")

    # Another identity, on the exact key and on a wildcard covering it: nothing arrives.
    intruder = cell.session("workcell_sim")
    start = time.time_ns()
    _flood(intruder, keys.override(cell.cell), cell.cell)
    _flood(intruder, "hrc/**", cell.cell)
    _flood(observer, keys.override(cell.cell), cell.cell)
    now = time.time_ns()
    wait_for(lambda: len(probe.since(now)) > 10, 5, "states after the floods")
    after = probe.since(start)
    assert after and all(s.k_override == 0.0 and s.applied_k == 0.0 for s in after)
    assert all(s.overrides_rejected == 0 for s in after), "intruder overrides reached the bridge"

    # Nor can another identity forge the robot's state, the FIS's input.
    forged = []
    observer.declare_subscriber(keys.robot_state(cell.cell), lambda s: forged.append(
        decode(RobotState, s.payload.to_bytes()).seq == 999_999))  # fmt: skip
    publisher = intruder.declare_publisher(keys.robot_state(cell.cell))
    genuine = probe.latest()
    for _ in range(10):
        publisher.put(encode(genuine.model_copy(update={"seq": 999_999})))
    now = time.time_ns()
    wait_for(lambda: len(probe.since(now)) > 10, 5, "states after the forgery")
    assert not any(forged), "a forged robot state went through the router"

    # The safety identity with a wrong password cannot even open a session.
    with pytest.raises(zenoh.ZError):
        cell.session("safety_fis", password="not-the-password")

    # The safety identity itself is obeyed. It keeps publishing through the checks below:
    # an override is in force for the watchdog's 0.1 s only, and the out-of-order one must
    # be older than the last accepted, however slowly this test runs.
    fis = cell.session("safety_fis")
    publisher = fis.declare_publisher(keys.override(cell.cell))
    done = threading.Event()

    def keep_publishing() -> None:
        seq = 10
        while not done.wait(0.02):
            seq += 1
            publisher.put(_override(cell.cell, seq, 0.8))

    heartbeat = threading.Thread(target=keep_publishing, daemon=True)
    heartbeat.start()
    try:
        wait_for(lambda: (s := probe.latest()) is not None and s.applied_k > 0.5, 10, "obeyed")
        assert probe.latest().k_override == 0.8

        # ...but not when it sends stale or out-of-order overrides (seqs 1 and 2: older).
        rejected = probe.latest().overrides_rejected
        now = time.time_ns()
        publisher.put(_override(cell.cell, 1, 1.0, stamp_ns=now - 1_000_000_000))
        # Older than the override in force, whether or not the heartbeat ran late meanwhile.
        in_force_ns = probe.latest().override_source_stamp_ns
        publisher.put(_override(cell.cell, 2, 1.0, stamp_ns=in_force_ns - 1_000_000))
        wait_for(lambda: probe.latest().overrides_rejected >= rejected + 2, 5, "both rejected")
        assert probe.latest().k_override == 0.8
    finally:
        done.set()
        heartbeat.join(5)
    for session in (fis, intruder, observer):
        session.close()
    assert cell.stop("robot_bridge") == 0
