"""ordered_map: the results of every item in the items' order, in workers or in process."""

from __future__ import annotations

import os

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
