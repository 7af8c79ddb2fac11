"""Work spread over worker processes, results in order, stopped cleanly by Ctrl-C.

Ctrl-C in a terminal interrupts the whole foreground process group. The workers ignore it,
so the caller alone gets a KeyboardInterrupt (no traceback per worker), and leaving the
generator, as that exception does, terminates the workers rather than letting them run the
rest of the work. A worker that dies (killed, out of memory) raises BrokenProcessPool in the
caller, as an exception in a worker raises that exception. Each worker computes on one numpy
thread.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

from threadpoolctl import threadpool_limits

Item = TypeVar("Item")
Result = TypeVar("Result")


def _start_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The workers already use the cores: numpy's default of a BLAS thread per core in each
    # would have the spare threads spin against the other workers.
    threadpool_limits(limits=1)


def ordered_map(
    function: Callable[[Item], Result], items: Sequence[Item], jobs: int
) -> Iterator[Result]:
    """`function` of each item, in order: in `jobs` processes (`function` a module-level
    function, items picklable) when there is more than one job and item, else in this one."""
    if jobs <= 1 or len(items) <= 1:
        yield from map(function, items)
        return
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_start_worker)
    # Submitted rather than mapped: Executor.map cancels the futures left when its iterator
    # closes, and on Python 3.11 the pool's own thread then raises (a thread traceback) as
    # it fails those futures for the workers terminated here.
    pending = [pool.submit(function, item) for item in items][::-1]  # run in order
    try:
        while pending:  # popped, so a result is not held here once it is yielded
            yield pending.pop().result()
    except BaseException:
        # Ctrl-C, an error, or the caller leaving early: the work left is not done.
        for worker in set(multiprocessing.active_children()) - before:
            worker.terminate()
        raise
    finally:
        pool.shutdown(wait=True)
