"""The FIS runs of one scenario journal against the constant-S runs of another, same seeds.

When a change alters what the FIS computes but not the constant baseline (checked with
`python -m tools.scenarios --out BASELINE --reproduce N`: the baseline's runs come back
identical), only the FIS mode needs running again. This puts the FIS runs of --fis beside
the baseline's constant runs of --baseline on the seeds both hold, and prints the same
aggregates and goal ratios as the scenario report. Runs of any code are taken; the code
digests of both are printed, and whether they are the code checked out's (if not,
`--reproduce N` on a journal shows whether this code gives the same runs).

    python benchmarks/compare_journals.py \\
        --fis docs/reports/closed_loop/fis_1000_new_track \\
        --baseline docs/reports/closed_loop/both_1000_next
"""

from __future__ import annotations

import one_core  # noqa: F401  (first: numpy on one thread, the repository importable)

# isort: split

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

from tools.scenarios.closed_loop import ScenarioConfig, ScenarioResult
from tools.scenarios.report import Journal, code_digest, summarise


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--fis", type=Path, required=True, help="folder of the FIS journal")
    parser.add_argument("--baseline", type=Path, required=True,
                        help="folder of the journal with the constant-S runs")  # fmt: skip
    args = parser.parse_args()
    config = ScenarioConfig()
    fis = _runs(args.fis, "fis", config)
    baseline = _runs(args.baseline, "constant", config)
    seeds = sorted(fis.keys() & baseline.keys())
    if not seeds:
        print("no seed has a FIS run in --fis and a constant run in --baseline", file=sys.stderr)
        return 2
    summary = summarise([run[s][1] for s in seeds for run in (fis, baseline)], config)
    this_code = code_digest()
    print(f"{len(seeds)} seeds ({seeds[0]} to {seeds[-1]}); this code is {this_code[:12]}")
    for name, runs, folder in (("FIS", fis, args.fis), ("constant", baseline, args.baseline)):
        digests = Counter(runs[s][0][:12] for s in seeds)
        print(f"  {name} runs from {folder}, by code {dict(digests)}")
    others = sum(fis[s][0] != this_code for s in seeds)
    if others:
        print(f"note: {others} of the FIS runs are not this code's; `python -m tools.scenarios "
              f"--out {args.fis} --reproduce N` shows whether it gives the same runs")  # fmt: skip
    print(json.dumps(summary, indent=2, default=str))
    broken = any(m["separation_violations"] or m["contacts"] for m in summary["modes"].values())
    return 1 if broken else 0


def _runs(folder: Path, mode: str, config: ScenarioConfig) -> dict[int, tuple[str, ScenarioResult]]:
    """The journal's runs of one mode by seed: (code digest, result), by any code."""
    entries = Journal(folder / "runs.jsonl", config).entries().items()
    return {seed: run for (seed, run_mode), run in entries if run_mode == mode}


if __name__ == "__main__":
    raise SystemExit(main())
