"""The runs of one mode of a scenario journal beside the baseline runs of another, same seeds.

When a change alters what one mode computes but not the others (checked with `python -m
tools.scenarios --out BASELINE --reproduce N`: the baseline's runs come back identical),
only that mode needs running again. This puts the runs of --mode (fis by default; predict,
the FIS with the reach predictor, or any other) of --runs beside the constant-S runs of
--baseline on the seeds both hold, and beside the baseline's FIS runs too when the mode is
not fis, and prints the same aggregates and goal ratios as the scenario report. Runs of any
code are taken; their code digests are printed beside the code checked out's (where they
differ, `--reproduce N` on a journal shows whether this code gives the same runs).

    python benchmarks/compare_journals.py --mode predict \\
        --runs docs/reports/closed_loop/predict_travel \\
        --baseline docs/reports/closed_loop/both_1000_travel
"""

from __future__ import annotations

import one_core  # noqa: F401  (first: numpy on one thread, the repository importable)

# isort: split

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

from services.predictor.settings import DEFAULT_MODEL
from tools.scenarios.closed_loop import MODES, ScenarioConfig, ScenarioResult
from tools.scenarios.report import Journal, summarise


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=Path, required=True,
                        help="folder of the journal with the runs of --mode")  # fmt: skip
    parser.add_argument("--mode", choices=MODES, default="fis", help="the mode compared")
    parser.add_argument("--baseline", type=Path, required=True,
                        help="folder of the journal of the constant-S (and FIS) runs")  # fmt: skip
    parser.add_argument("--predictor-model", type=Path, default=DEFAULT_MODEL,
                        help="the predict runs' region model (this code's digest)")  # fmt: skip
    args = parser.parse_args()
    if args.mode == "constant":
        parser.error("--mode constant is the baseline itself")
    config = ScenarioConfig(predictor_model=str(args.predictor_model))
    compared = _runs(args.runs, args.mode, config)
    baselines = [("constant", _runs(args.baseline, "constant", config))]
    if args.mode != "fis":
        baselines.append(("fis", _runs(args.baseline, "fis", config)))
    seeds = sorted(set(compared).intersection(*(runs for _, runs in baselines)))
    if not seeds:
        print(f"no seed has a {args.mode} run in --runs and a "
              f"{' and a '.join(name for name, _ in baselines)} run in --baseline",
              file=sys.stderr)  # fmt: skip
        return 2
    sets = [(args.mode, compared, args.runs)] + [(n, r, args.baseline) for n, r in baselines]
    summary = summarise([runs[s][1] for s in seeds for _, runs, _ in sets], config)
    print(f"{len(seeds)} seeds ({seeds[0]} to {seeds[-1]})")
    journal = Journal(args.runs / "runs.jsonl", config)
    for name, runs, folder in sets:
        digests = Counter(runs[s][0][:12] for s in seeds)
        this_code = journal.code(name)
        print(f"  {name} runs from {folder}, by code {dict(digests)}; this code: "
              f"{this_code[:12] if this_code else 'unknown (no region model)'}")  # fmt: skip
        others = sum(runs[s][0] != this_code for s in seeds)
        if others:
            print(f"  note: {others} of them are not this code's; `python -m tools.scenarios "
                  f"--out {folder} --reproduce N` shows if it gives the same runs")  # fmt: skip
    if args.mode != "fis":
        fis = dict(baselines)["fis"]
        for line in _paired(args.mode, [(compared[s][1], fis[s][1]) for s in seeds]):
            print(line)
    print(json.dumps(summary, indent=2, default=str))
    broken = any(m["separation_violations"] or m["contacts"] for m in summary["modes"].values())
    return 1 if broken else 0


PAIRED = ("min_true_distance_moving_m", "min_true_margin_m", "stop_time_s", "near_stop_time_s",
          "cycles")  # fmt: skip


def _paired(mode: str, pairs: list[tuple[ScenarioResult, ScenarioResult]]) -> list[str]:
    """Seed by seed against the FIS alone: in how many runs each metric came out larger or
    smaller, and the mean difference."""
    lines = [f"{mode} against fis, seed by seed ({len(pairs)} pairs):"]
    for metric in PAIRED:
        differences = [getattr(run, metric) - getattr(fis, metric) for run, fis in pairs]
        finite = [d for d in differences if math.isfinite(d)]
        larger, smaller = sum(d > 1e-12 for d in finite), sum(d < -1e-12 for d in finite)
        mean = sum(finite) / len(finite) if finite else math.nan
        lines.append(f"  {metric:<28} larger in {larger}, smaller in {smaller}, "
                     f"mean difference {mean:+.4f}")  # fmt: skip
    return lines


def _runs(folder: Path, mode: str, config: ScenarioConfig) -> dict[int, tuple[str, ScenarioResult]]:
    """The journal's runs of one mode by seed: (code digest, result), by any code."""
    entries = Journal(folder / "runs.jsonl", config).entries().items()
    return {seed: run for (seed, run_mode), run in entries if run_mode == mode}


if __name__ == "__main__":
    raise SystemExit(main())
