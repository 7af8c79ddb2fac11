"""Imported first by every benchmark: numpy on one thread, the repository importable.

The thread settings must be in the environment before numpy is first imported, and a
benchmark run as a script (`python benchmarks/bench_x.py`) needs the repository root on the
import path; both happen here, once, so every benchmark measures the same way.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)
# Those set here, not by the caller: a benchmark that starts services takes them back out,
# so the services run as users start them.
SET_HERE = tuple(v for v in THREAD_VARIABLES if v not in os.environ)
for _var in SET_HERE:
    os.environ[_var] = "1"

import time  # noqa: E402

import numpy as np  # noqa: E402  (after the thread settings above)

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def pin() -> int | None:
    """Pin this process to the last allowed core; that core, or None where unsupported."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    core = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return core


def per_call_s(fn, calls) -> np.ndarray:
    """Time of each call `fn(*args)` for args in `calls`, in seconds (includes the ~0.1 us of
    the two clock reads)."""
    clock = time.perf_counter_ns
    times = np.empty(len(calls))
    for i, args in enumerate(calls):
        t0 = clock()
        fn(*args)
        times[i] = clock() - t0
    return times / 1e9


def block_mean_s(fn, calls) -> float:
    """Mean time of one call in seconds, timing the whole loop (no per-call clock reads)."""
    t0 = time.perf_counter()
    for args in calls:
        fn(*args)
    return (time.perf_counter() - t0) / len(calls)
