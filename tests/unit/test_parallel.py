"""ordered_map: the results of every item in the items' order, in workers or in process."""

from __future__ import annotations

import os
import signal
from concurrent.futures.process import BrokenProcessPool

import pytest

from tools.parallel import ordered_map


def _square_and_pid(value: int) -> tuple[int, int]:
    return value * value, os.getpid()


@pytest.mark.parametrize("jobs", [1, 2])
def test_results_come_in_the_items_order(jobs):
    results = list(ordered_map(_square_and_pid, list(range(12)), jobs))
    assert [square for square, _ in results] == [i * i for i in range(12)]
    in_this_process = {pid for _, pid in results} == {os.getpid()}
    assert in_this_process == (jobs == 1)


def test_a_worker_error_reaches_the_caller():
    with pytest.raises(ZeroDivisionError):
        list(ordered_map(_reciprocal, [1, 2, 0, 4], 2))


def _reciprocal(value: int) -> float:
    return 1 / value


def _killed_at_two(value: int) -> int:
    if value == 2:
        os.kill(os.getpid(), signal.SIGKILL)  # as the out-of-memory killer would
    return value


@pytest.mark.timeout(60)
def test_a_worker_that_dies_fails_the_map_rather_than_hang_it():
    with pytest.raises(BrokenProcessPool):
        list(ordered_map(_killed_at_two, [0, 1, 2, 3], 2))


def _blas_threads(_: int) -> list[int]:
    from threadpoolctl import threadpool_info

    return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]


def test_each_worker_computes_on_one_numpy_thread():
    import numpy  # noqa: F401  (loaded before the workers start, as the callers have it)

    if max(_blas_threads(0)) == 1:
        pytest.skip("numpy computes on one thread here already: the limit is not seen")
    # One pool per BLAS library loaded (numpy's, scipy's, torch's after other tests).
    assert [set(pools) for pools in ordered_map(_blas_threads, [0, 1, 2], 2)] == [{1}] * 3
