"""python -m tools.scenarios: closed-loop scenarios and their report.

    python -m tools.scenarios --seeds 50 --jobs 2 --out out/scenarios

Runs every seed in the FIS mode and in the constant-S ISO/TS 15066 baseline (the same
worker, motions, tools and decoys for both), in lockstep and in process: the simulator, the
perception pipeline with its person detector, the safety monitor and the robot bridge's
gate, watchdog and governor. `--modes fis,constant,ideal` adds the ideal bound: the true
distance in place of perception and S at its floor B + C + Z_S + Z_R, the least stop time a
monitor of this family that never overestimates the distance reaches in these scenarios;
`floor` the same floor of S on perception (alpha held at 0; an analysis, not a monitor), so
that the gap between the FIS and the bound splits into the velocity terms and perception.
`predict` is the FIS with the reach predictor in the loop, on the region model of
--predictor-model (`python -m services.predictor default-model` makes it): what slowing
before a predicted reach costs and buys, against the FIS on the same seeds.
Prints the aggregates and writes summary.json, report.md and the plots to --out: figs. 15
and 17 from a FIS run, fig. 18 when a seed ran in both the FIS and the constant mode; the
last line names what was written. Exit code 1 if any run broke the separation invariant or
had a contact, 130 when stopped with Ctrl-C (which ends the workers and keeps the journal).

Each run's metrics go to --out/runs.jsonl as it ends, stamped with a digest of the code and
the scenario settings: a long run that is stopped keeps what it did, and the same command
again (same code, same settings) takes those runs up and does only the rest.
`--reproduce N` runs N of a journal's runs again with this code, whatever code made them,
and compares every metric: whether later changes alter what a scenario computes (metrics
that differ only in their last digits, relative 1e-9, are the same run rounded otherwise).

    python -m tools.scenarios --out docs/reports/closed_loop/both_1000 --reproduce 24
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from services.predictor.settings import DEFAULT_MODEL
from tools.progress import print_progress
from tools.scenarios.closed_loop import MODES, ScenarioConfig
from tools.scenarios.report import (
    ROUNDING_REL_TOL,
    Journal,
    Reproduction,
    reproduce,
    run_many,
    summarise,
    write_report,
)


class _Help(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """The description as written, every option with its default."""


def _number(kind: type, low: float, strict: bool):
    """An argparse type: a `kind` above `low` (at least `low` unless `strict`)."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (value > low if strict else value >= low) or not math.isfinite(value):
            raise argparse.ArgumentTypeError(
                f"must be a finite number {'>' if strict else '>='} {low}: {text}"
            )
        return value

    return parse


def _parser(prog: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=_Help,
        allow_abbrev=False,  # "--seed 3" must not run 3 seeds
    )  # fmt: skip
    parser.add_argument("--seeds", type=_number(int, 1, False), default=50,
                        help="scenarios (seeds first..)")  # fmt: skip
    parser.add_argument("--first-seed", type=_number(int, 0, False), default=1,
                        help="the first seed")  # fmt: skip
    parser.add_argument("--modes", default="fis,constant",
                        help="comma-separated, from fis, constant, ideal (the bound: true "
                        "distance, S at its floor) and floor (perception, S at its floor: "
                        "an analysis, not a monitor) and predict (the FIS with the reach "
                        "predictor)")  # fmt: skip
    parser.add_argument("--predictor-model", type=Path, default=DEFAULT_MODEL,
                        help="the region model of the predict mode")  # fmt: skip
    parser.add_argument("--duration", type=_number(float, 0.0, True),
                        default=ScenarioConfig.duration_s, help="seconds per scenario")  # fmt: skip
    parser.add_argument("--latency", type=_number(float, 0.0, False),
                        default=ScenarioConfig.latency_s,
                        help="capture-to-applied latency of the loop (s)")  # fmt: skip
    parser.add_argument("--jobs", type=_number(int, 1, False), default=os.cpu_count() or 1,
                        help="processes")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("out/scenarios"),
                        help="folder of the journal (runs.jsonl), report and plots")  # fmt: skip
    parser.add_argument("--fresh", action="store_true",
                        help="run every scenario again: forget the journal of --out "
                        "(runs.jsonl), whose runs are otherwise taken up when the code and "
                        "settings are the same")  # fmt: skip
    parser.add_argument("--reproduce", type=_number(int, 1, False), metavar="N",
                        help="run N of the journal's runs again (whatever code made them: the "
                        "extremes first, then a random sample) and compare every metric; exit 1 "
                        "if any differs by more than rounding (relative 1e-9). Runs nothing "
                        "else and writes nothing")  # fmt: skip
    return parser


def main(
    argv: Sequence[str] | None = None, *, prog: str = "python -m tools.scenarios",
    description: str | None = None, defaults: dict | None = None,
) -> int:  # fmt: skip
    """The command line; a wrapper (a benchmark) may name itself and change defaults."""
    parser = _parser(prog, __doc__ if description is None else description)
    parser.set_defaults(**(defaults or {}))
    args = parser.parse_args(argv)
    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip())
    if not modes or any(m not in MODES for m in modes):
        print(f"need --modes from {','.join(MODES)}", file=sys.stderr)
        return 2
    if "predict" in modes and not args.predictor_model.is_file():
        print(f"the predict mode needs a region model: no file {args.predictor_model} (python "
              "-m services.predictor default-model makes one)", file=sys.stderr)  # fmt: skip
        return 2
    config = ScenarioConfig(duration_s=args.duration, latency_s=args.latency,
                            predictor_model=str(args.predictor_model))  # fmt: skip
    path = args.out / "runs.jsonl"
    try:
        if args.reproduce is not None:
            return _reproduce(Journal(path, config), args.reproduce, args.jobs)
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        return _run(Journal(path, config, fresh=args.fresh), seeds, modes, args)
    except KeyboardInterrupt:
        kept = len(Journal(path, config).done())
        print(f"\nstopped: {path} holds {kept} runs of this code with these settings, which "
              "the same command takes up", file=sys.stderr)  # fmt: skip
        return 130


def _run(journal: Journal, seeds: range, modes: tuple[str, ...], args: argparse.Namespace) -> int:
    config = journal.config
    results = run_many(
        seeds,
        modes,
        config,
        jobs=args.jobs,
        progress=lambda d, t: print_progress(d, t, "scenarios"),
        journal=journal,
    )
    summary = summarise(results, config)
    written = write_report(results, summary, args.out, config,
                           note=lambda text: print(text, file=sys.stderr))  # fmt: skip
    print((args.out / "report.md").read_text())
    print("written: " + ", ".join(str(path) for path in written))
    broken = any(m["separation_violations"] or m["contacts"] for m in summary["modes"].values())
    return 1 if broken else 0


def _reproduce(journal: Journal, count: int, jobs: int) -> int:
    entries = journal.entries()
    if not entries:
        print(f"no runs with these settings in {journal.path} to run again", file=sys.stderr)
        return 2
    if any(mode == "predict" for _, mode in entries) and journal.code("predict") is None:
        model = journal.config.predictor_model
        print(f"{journal.path} holds predict runs: they need the region model, and there is "
              f"no file {model} (--predictor-model)", file=sys.stderr)  # fmt: skip
        return 2
    runs = reproduce(journal, count, jobs, lambda d, t: print_progress(d, t, "again"))
    for run in runs:
        print(_reproduction_line(run))
    same = sum(not run.differences for run in runs)
    exact = sum(not run.differences and not run.rounding for run in runs)
    print(f"{same} of {len(runs)} runs of {journal.path} reproduced by this code ({exact} "
          f"exactly, {same - exact} to rounding: relative {ROUNDING_REL_TOL:g})")  # fmt: skip
    return 0 if same == len(runs) else 1


def _reproduction_line(run: Reproduction) -> str:
    if run.differences:
        verdict = "DIFFERS: " + _changes(run.differences)
    elif run.rounding:
        verdict = "the same to rounding: " + _changes(run.rounding)
    else:
        verdict = "identical"
    return f"seed {run.seed:>5} {run.mode:<8} (journal code {run.journal_code}) {verdict}"


def _changes(metrics: dict[str, tuple[float, float]]) -> str:
    return ", ".join(f"{k} {old} -> {new}" for k, (old, new) in metrics.items())


if __name__ == "__main__":
    raise SystemExit(main())
