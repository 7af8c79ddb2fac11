"""Shared test fixtures: the shared data folder and an isolated in-process zenoh session."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def shared_data(*parts: str) -> Path:
    """A path under ../shared/data, skipping the test when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} is absent (the shared data folder ships beside the repository)")
    return path


def wait_for(condition: Callable[[], object], timeout_s: float = 10.0, what: str = "") -> object:
    """Poll `condition` until it returns something truthy, or fail after the timeout."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or condition}")
        time.sleep(0.01)


def interrupt_when(
    process: subprocess.Popen, ready: Callable[[], object], timeout_s: float, what: str
) -> tuple:
    """Once `ready`, Ctrl-C as a terminal sends it (to the process's whole group, which it
    leads); its output. The group is killed if it is still there when this ends."""
    try:
        wait_for(ready, timeout_s, what)
        os.killpg(process.pid, signal.SIGINT)
        return process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


@pytest.fixture
def isolated_session() -> Iterator[object]:
    from common.session import open_session

    session = open_session(None)
    try:
        yield session
    finally:
        session.close()
