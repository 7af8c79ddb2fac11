"""Real processes over loopback: a router on a free port and services by their contract CLI."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from launcher.health import tcp_alive
from launcher.supervisor import Credentials, free_port, router_argv, service_argv
from tests.conftest import REPO, wait_for

IDENTITIES = ("safety_fis", "robot_bridge", "workcell_sim", "sensor_fusion", "observer")


@dataclass
class Cell:
    """A router and the processes started against it, all ended at teardown."""

    tmp: Path
    cell: str
    credentials: Credentials | None
    endpoint: str = ""
    processes: dict[str, subprocess.Popen] = field(default_factory=dict)
    # Closed at teardown too: an open session's callback thread would keep pytest from exiting.
    sessions: list[zenoh.Session] = field(default_factory=list)

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> None:
        log = open(self.tmp / f"{name}.log", "wb")  # noqa: SIM115
        self.processes[name] = subprocess.Popen(
            argv, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})},
        )  # fmt: skip

    def start_router(self) -> None:
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        dictionary = None if self.credentials is None else self.credentials.dictionary
        self.start("router", router_argv(self.endpoint, dictionary))
        wait_for(lambda: tcp_alive(f"127.0.0.1:{port}"), 20, "router port")

    def identity_env(self, identity: str) -> dict[str, str]:
        if self.credentials is None:
            return {}
        return {
            "HRC_USER": identity,
            "HRC_PASSWORD_FILE": str(self.credentials.password_file(identity)),
        }

    def start_service(self, service: str, *extra: str) -> None:
        argv = service_argv(service, self.cell, self.endpoint, list(extra))
        self.start(service, argv, self.identity_env(service))

    def session(self, identity: str, password: str | None = None) -> zenoh.Session:
        config = {
            "mode": "client",
            "connect": {"endpoints": [self.endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        }
        if self.credentials is not None:
            pw = password if password is not None else self.credentials.passwords[identity]
            config["transport"] = {"auth": {"usrpwd": {"user": identity, "password": pw}}}
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
        self.sessions.append(session)
        return session

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def stop(self, name: str, sig: int = signal.SIGTERM, timeout_s: float = 15) -> int:
        process = self.processes[name]
        if process.poll() is None:
            process.send_signal(sig)
        try:
            return process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            # Its stacks (run_service dumps them on SIGUSR1) say where it was: once in CI a
            # bridge outlived SIGTERM by 15 s.
            process.send_signal(signal.SIGUSR1)
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(2)
            raise AssertionError(f"{name} still running {timeout_s} s after "
                                 f"{signal.Signals(sig).name}; its log:\n"
                                 f"{self.log(name)[-3000:]}") from None  # fmt: skip

    def close(self) -> None:
        try:
            for session in self.sessions:
                if not session.is_closed():
                    session.close()
        finally:
            self._end_processes()

    def _end_processes(self) -> None:
        for name in [n for n in self.processes if n != "router"] + ["router"]:
            process = self.processes.get(name)
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGTERM)
                try:
                    process.wait(10)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()


@pytest.fixture
def secure_cell(tmp_path) -> Iterator[Cell]:
    credentials = Credentials(tmp_path / "secrets", IDENTITIES).write()
    cell = Cell(tmp_path, "e2e", credentials)
    cell.start_router()
    try:
        yield cell
    finally:
        cell.close()
