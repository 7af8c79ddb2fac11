"""Benchmark of the closed-loop proof (issue 4): many randomised lockstep scenarios.

Runs `python -m tools.scenarios` on --seeds scenarios (default 1000) in the FIS mode and the
constant-S baseline, and prints the aggregate against the goals: zero separation violations
and contacts, stop time at least 60 % lower than the baseline, cycle time at most 1.25x the
cycle with nobody present. 7 to 10 runs a minute with --jobs 2 on the 2 cores here (1,000
seeds in one mode: 100 to 150 minutes). Each run is journaled as it ends
(--out/runs.jsonl): stopped, the same command with the same code takes up where it was.

    python benchmarks/bench_closed_loop.py --seeds 1000 --jobs 2 --out out/closed_loop
"""

from __future__ import annotations

import one_core  # noqa: F401  (first: numpy on one thread, the repository importable)

# isort: split

from pathlib import Path

from tools.scenarios.__main__ import main

if __name__ == "__main__":
    raise SystemExit(main(prog="python benchmarks/bench_closed_loop.py", description=__doc__,
                          defaults={"seeds": 1000, "out": Path("out/closed_loop")}))  # fmt: skip
