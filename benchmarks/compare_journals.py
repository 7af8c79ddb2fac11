"""The FIS runs of one scenario journal against the constant-S runs of another, same seeds.

When a change alters what the FIS computes but not the constant baseline (checked with
`python -m tools.scenarios --out BASELINE --reproduce N`: the baseline's runs come back
identical), only the FIS mode needs running again. This puts the new FIS runs (those of the
code checked out, from --fis) beside the baseline's constant runs (any code, from
--baseline; their code digests are printed) on the seeds both hold, and prints the same
aggregates and goal ratios as the scenario report.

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

from tools.scenarios.closed_loop import ScenarioConfig
from tools.scenarios.report import Journal, summarise


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--fis", type=Path, required=True, help="folder of the FIS journal")
    parser.add_argument("--baseline", type=Path, required=True,
                        help="folder of the journal with the constant-S runs")  # fmt: skip
    args = parser.parse_args()
    config = ScenarioConfig()
    fis = {seed: r for (seed, mode), r in Journal(args.fis / "runs.jsonl", config).done().items()
           if mode == "fis"}  # fmt: skip
    baseline = {seed: (digest, r) for (seed, mode), (digest, r)
                in Journal(args.baseline / "runs.jsonl", config).entries().items()
                if mode == "constant"}  # fmt: skip
    seeds = sorted(fis.keys() & baseline.keys())
    if not seeds:
        print("no seed has a FIS run of this code in --fis and a constant run in --baseline",
              file=sys.stderr)  # fmt: skip
        return 2
    digests = Counter(baseline[s][0] for s in seeds)
    summary = summarise([r for s in seeds for r in (fis[s], baseline[s][1])], config)
    print(f"{len(seeds)} seeds ({seeds[0]} to {seeds[-1]}): FIS runs of this code from "
          f"{args.fis}, constant runs from {args.baseline} (code {dict(digests)})")  # fmt: skip
    print(json.dumps(summary, indent=2, default=str))
    broken = any(m["separation_violations"] or m["contacts"] for m in summary["modes"].values())
    return 1 if broken else 0


if __name__ == "__main__":
    raise SystemExit(main())
