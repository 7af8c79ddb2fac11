"""Start the router and the services as separate processes and keep them running.

Every process is started by the command-line contract of DESIGN.md
(`python -m services.<name> --cell ... --connect ...`), with its own identity when the router
requires authentication. A process that dies is restarted with a back-off; `stop` sends
SIGTERM to all, waits, and kills what does not exit in time.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from common import keys

log = logging.getLogger(__name__)

ALL_SERVICES = keys.SERVICES
REPO = Path(__file__).resolve().parents[1]


def implemented_services() -> tuple[str, ...]:
    """The services of this checkout: those with a `__main__` module."""
    return tuple(s for s in ALL_SERVICES if (REPO / "services" / s / "__main__.py").exists())


def shared_variables(environ: dict[str, str], services: tuple[str, ...]) -> dict[str, list[str]]:
    """The HRC_* variables set in `environ` that several of `services` read with different
    defaults: a value meant for one reaches them all (the predictor's
    HRC_ROBOT_STATE_TIMEOUT_S, 0.1 s, is also the safety FIS's stale-state stop, 0.05 s).
    Those with one default everywhere (HRC_CLOCK, the connection settings) are meant alike."""
    from common.settings import ENV_PREFIX, ServiceSettings

    readers: dict[str, dict[str, object]] = {}
    for service in services:
        module = importlib.import_module(f"services.{service}.settings")
        model = next(v for k, v in vars(module).items() if k.endswith("Settings")
                     and isinstance(v, type) and issubclass(v, ServiceSettings)
                     and v is not ServiceSettings)  # fmt: skip
        for name, info in model.model_fields.items():
            variable = ENV_PREFIX + name.upper()
            if variable in environ:
                readers.setdefault(variable, {})[service] = info.default
    return {variable: list(defaults) for variable, defaults in sorted(readers.items())
            if len(set(map(repr, defaults.values()))) > 1}  # fmt: skip


def warn_shared_variables(services: tuple[str, ...]) -> None:
    for variable, readers in shared_variables(dict(os.environ), services).items():
        log.warning("%s is set, and %s read it alike: a value meant for one changes them "
                    "all (give it in one service's --config file instead)", variable,
                    " and ".join(readers))  # fmt: skip


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def port_in_use(port: int) -> OSError | None:
    """Why the router could not listen on this loopback port, or None when it can."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        # As a listener binds: connections of a cell just stopped (TIME_WAIT) do not count.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError as error:
            return error
    return None


@dataclass
class Credentials:
    """A router dictionary with one random password per identity, written under `folder`."""

    folder: Path
    identities: tuple[str, ...]
    passwords: dict[str, str] = field(default_factory=dict)

    def write(self) -> Credentials:
        self.folder.mkdir(parents=True, exist_ok=True)
        os.chmod(self.folder, 0o700)
        self.passwords = {name: secrets.token_urlsafe(16) for name in self.identities}
        lines = [f"{name}:{pw}" for name, pw in self.passwords.items()]
        self.dictionary.write_text("\n".join(lines) + "\n")
        for name, password in self.passwords.items():
            self.password_file(name).write_text(password + "\n")
        return self

    @property
    def dictionary(self) -> Path:
        return self.folder / "credentials.txt"

    def password_file(self, identity: str) -> Path:
        return self.folder / f"{identity}.password"


@dataclass
class ProcessSpec:
    name: str
    argv: list[str]
    env: dict[str, str]
    restart: bool = True


@dataclass
class _Running:
    spec: ProcessSpec
    process: subprocess.Popen
    started: float
    restarts: int = 0
    log_file: object = None


class Supervisor:
    """Runs a set of processes, restarting any that exits while the supervisor is up."""

    def __init__(self, log_dir: Path, max_restarts: int = 5) -> None:
        self._log_dir = log_dir
        self._max_restarts = max_restarts
        self._running: dict[str, _Running] = {}
        self.restarts: dict[str, int] = {}
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, spec: ProcessSpec) -> None:
        log_file = open(self._log_dir / f"{spec.name}.log", "ab")  # noqa: SIM115
        env = {**os.environ, **spec.env}
        process = subprocess.Popen(
            spec.argv, env=env, stdout=log_file, stderr=subprocess.STDOUT, cwd=REPO
        )
        previous = self._running.get(spec.name)
        restarts = previous.restarts if previous else 0
        self._running[spec.name] = _Running(spec, process, time.monotonic(), restarts, log_file)
        log.info("started %s (pid %d)", spec.name, process.pid)

    def poll(self) -> None:
        """Restart processes that died; call this periodically."""
        for name, running in list(self._running.items()):
            code = running.process.poll()
            if code is None or not running.spec.restart:
                continue
            if running.restarts >= self._max_restarts:
                log.error("%s exited with %s and used up its restarts", name, code)
                running.spec.restart = False
                continue
            backoff = min(5.0, 0.5 * 2**running.restarts)
            if time.monotonic() - running.started < backoff:
                continue
            log.warning("%s exited with code %s: restarting (see %s.log)", name, code, name)
            running.restarts += 1
            self.restarts[name] = running.restarts
            running.log_file.close()
            self.start(running.spec)

    def pid(self, name: str) -> int:
        return self._running[name].process.pid

    def exit_codes(self) -> dict[str, int | None]:
        return {n: r.process.poll() for n, r in self._running.items()}

    def stop(self, timeout_s: float = 10.0) -> dict[str, int | None]:
        """SIGTERM every process (services first, router last); kill what lingers."""
        order = [n for n in self._running if n != "router"] + (
            ["router"] if "router" in self._running else []
        )
        for name in order:
            running = self._running[name]
            running.spec.restart = False
            if running.process.poll() is None:
                running.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for name in order:
            process = self._running[name].process
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.error("%s did not stop within %.0f s: killing it (stacks in %s.log)",
                          name, timeout_s, name)  # fmt: skip
                process.send_signal(signal.SIGUSR1)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    process.wait(1.0)
                process.kill()
                process.wait()
            with contextlib.suppress(Exception):
                self._running[name].log_file.close()
        return self.exit_codes()


def service_argv(
    service: str, cell: str, endpoint: str, extra: list[str] | None = None
) -> list[str]:
    """The contract command of a service."""
    return [
        sys.executable, "-m", f"services.{service}",
        "--cell", cell, "--connect", endpoint, "--mode", "client",
        *(extra or []),
    ]  # fmt: skip


def router_argv(endpoint: str, dictionary: Path | None) -> list[str]:
    argv = [sys.executable, "-m", "services.router", "--listen", endpoint]
    if dictionary is not None:
        argv += ["--auth-dictionary", str(dictionary)]
    return argv


def identity_env(credentials: Credentials | None, identity: str) -> dict[str, str]:
    if credentials is None:
        return {}
    return {"HRC_USER": identity, "HRC_PASSWORD_FILE": str(credentials.password_file(identity))}
