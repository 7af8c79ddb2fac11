"""Shared test fixtures: the shared data folder and an isolated in-process zenoh session."""

from __future__ import annotations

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


@pytest.fixture
def isolated_session() -> Iterator[object]:
    from common.session import open_session

    session = open_session(None)
    try:
        yield session
    finally:
        session.close()
