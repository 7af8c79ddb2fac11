"""Many closed-loop scenarios, their summary and the report's plots.

Consumes scenario results (FIS mode and the constant-S baseline on the same seeds); produces
the aggregate metrics (separation violations, contacts, margins, stop and cycle time against
the baseline and against the cell with nobody in it), a JSON summary, a markdown table and
the plots of Costanzo et al.'s figs. 15 (alpha with and without temperature), 17 (d, S, nu*S
and k over time) and 18 (where the constant-S baseline stops the robot). A `Journal` keeps
each run's metrics as it ends, for a long run to be stopped and taken up again.
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from tools.parallel import ordered_map
from tools.scenarios.closed_loop import (
    MODES,
    Mode,
    ScenarioConfig,
    ScenarioResult,
    Series,
    cycles_without_person,
    run_scenario,
)

REPOSITORY = Path(__file__).resolve().parents[2]

GOAL_STOP_REDUCTION = 0.60
GOAL_CYCLE_RATIO = 1.25


def _run(args: tuple[int, Mode, ScenarioConfig]) -> ScenarioResult:
    return run_scenario(*args)


def _metrics(result: ScenarioResult) -> dict:
    """A run's metrics, as journaled and summarised: everything but its series."""
    return {k: v for k, v in asdict(result).items() if k != "series"}


# What a scenario runs: the simulator, perception (with the detector's weights), the safety
# monitor, the robot bridge and the scenario runner. The predictor and the offline tools are
# left out, so work on them does not void a journal of closed-loop runs; the predict mode's
# runs depend on the predictor and its model too.
SCENARIO_CODE = (
    "common",
    "services/robot_bridge",
    "services/safety_fis",
    "services/sensor_fusion",
    "services/workcell_sim",
    "tools/scenarios",
    "tools/simcell.py",
    "tools/progress.py",
    "tools/parallel.py",
)


PREDICTOR_CODE = ("services/predictor",)


COMPUTING_LIBRARIES = ("numpy", "scipy", "torch", "numba", "llvmlite",
                       "opencv-python-headless", "filterpy")  # fmt: skip


def code_digest(root: Path = REPOSITORY, predictor_model: Path | None = None) -> str:
    """Digest of what a scenario runs: every file of `SCENARIO_CODE` (code, robot spheres,
    detector weights) and the versions of the libraries that compute: a journal's results
    are reused only by the same code. With `predictor_model` (the predict mode), also the
    predictor's code and that model file."""
    digest = hashlib.sha256()
    digest.update(f"python {platform.python_version()}".encode())
    for package in COMPUTING_LIBRARIES:
        digest.update(f"{package} {_version(package)}".encode())
    entries = SCENARIO_CODE + (PREDICTOR_CODE if predictor_model is not None else ())
    for entry in entries:
        top = root / entry
        paths = [top] if top.is_file() else sorted(top.rglob("*"))
        for path in paths:
            if path.is_file() and "__pycache__" not in path.parts:
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    if predictor_model is not None:
        digest.update(b"region model")
        digest.update(predictor_model.read_bytes())
    return digest.hexdigest()[:16]


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "absent"


class Journal:
    """Each finished run's metrics, one JSON line as it ends: a long run that stops keeps
    what it did, and a later run with the same code and settings takes those runs up."""

    def __init__(self, path: Path, config: ScenarioConfig, fresh: bool = False) -> None:
        self.path = path
        self.config = config
        self._settings = journal_settings(config)
        # Taken now: runs journaled later are of the code as it was when they started.
        model = Path(config.predictor_model) if config.predictor_model else None
        self._codes = {
            "scenario": code_digest(),
            "predict": code_digest(predictor_model=model) if model and model.is_file() else None,
        }
        if fresh and path.exists():
            path.unlink()

    def code(self, mode: str) -> str | None:
        """The digest of the code a run of `mode` runs (predict: the predictor and its model
        besides; None without the model, so that no journaled predict run is taken up)."""
        return self._codes["predict" if mode == "predict" else "scenario"]

    def done(self) -> dict[tuple[int, str], ScenarioResult]:
        """The runs already journaled by this code with these settings (without series)."""
        return {key: result for key, (digest, result) in self.entries().items()
                if digest == self.code(key[1])}  # fmt: skip

    def entries(self) -> dict[tuple[int, str], tuple[str, ScenarioResult]]:
        """Every run journaled with these settings, by any code: (its code digest, result)."""
        if not self.path.exists():
            return {}
        runs = {}
        for line in self.path.read_text().splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:  # a line cut short when the last run was stopped
                continue
            if entry.get("config") == self._settings and "result" in entry:
                result = ScenarioResult(**entry["result"], series=Series())
                runs[(result.seed, result.mode)] = (entry.get("code"), result)
        return runs

    def add(self, result: ScenarioResult) -> None:
        metrics = _metrics(result)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a") as file:
            stamp = {"code": self.code(result.mode), "config": self._settings}
            file.write(json.dumps({**stamp, "result": metrics}) + "\n")


def journal_settings(config: ScenarioConfig) -> dict:
    """The settings a journaled run is stamped with: all but the predict mode's model, which
    is in that mode's code digest instead (so the other modes' runs are taken up whether a
    model is named or not, and a model by another path is the same model)."""
    return {k: v for k, v in asdict(config).items() if k != "predictor_model"}


def run_many(
    seeds: Iterable[int],
    modes: tuple[Mode, ...],
    config: ScenarioConfig,
    jobs: int = 1,
    progress: Callable[[int, int], None] | None = None,
    journal: Journal | None = None,
) -> list[ScenarioResult]:
    """Every (seed, mode), in `jobs` processes; results in (seed, mode) order. With a
    journal, runs it holds are taken from it and new ones added to it as they end."""
    work = [(seed, mode, config) for seed in seeds for mode in modes]
    results = journal.done() if journal is not None else {}
    todo = [w for w in work if (w[0], w[1]) not in results]
    done = len(work) - len(todo)
    if progress is not None and done:
        progress(done, len(work))
    for result in ordered_map(_run, todo, jobs):
        results[(result.seed, result.mode)] = result
        if journal is not None:
            journal.add(result)
        done += 1
        if progress is not None:
            progress(done, len(work))
    return [results[(seed, mode)] for seed, mode, _ in work]


def summarise(results: list[ScenarioResult], config: ScenarioConfig) -> dict:
    """Aggregates per mode, and the FIS against the constant baseline on the same seeds."""
    free_cycles = cycles_without_person(config)
    summary: dict = {"scenarios": len({r.seed for r in results}), "duration_s": config.duration_s,
                     "cycles_without_person": free_cycles, "modes": {}}  # fmt: skip
    for mode in sorted({r.mode for r in results}):
        runs = [r for r in results if r.mode == mode]
        cycles = float(np.mean([r.cycles for r in runs]))
        summary["modes"][mode] = {
            "runs": len(runs),
            "separation_violations": sum(r.separation_violations for r in runs),
            "runs_with_violations": sum(r.separation_violations > 0 for r in runs),
            "contacts": sum(r.contacts for r in runs),
            "min_margin_m": min(r.min_margin_m for r in runs),
            "max_override_age_s": max(r.max_override_age_s for r in runs),
            "min_true_distance_moving_m": min(r.min_true_distance_moving_m for r in runs),
            # NaN where every run was journaled before these were measured.
            "min_true_margin_m": _journaled(min, [r.min_true_margin_m for r in runs]),
            "max_distance_overestimate_m": _journaled(
                max, [r.max_distance_overestimate_m for r in runs]
            ),
            "mean_near_stop_time_s": _journaled(np.mean, [r.near_stop_time_s for r in runs]),
            "mean_stop_time_s": float(np.mean([r.stop_time_s for r in runs])),
            "mean_stop_fail_safe_s": float(np.mean([r.stop_fail_safe_s for r in runs])),
            "mean_stop_below_floor_s": _journaled(np.mean, [r.stop_below_floor_s for r in runs]),
            "runs_with_stop_below_floor": sum(not math.isnan(r.stop_below_floor_s) for r in runs),
            "mean_reduced_time_s": float(np.mean([r.reduced_time_s for r in runs])),
            "mean_prediction_slowed_s": _journaled(np.mean, [r.prediction_slowed_s for r in runs]),
            "mean_cycles": cycles,
            "cycle_time_ratio": free_cycles / cycles if cycles > 0 else math.inf,
        }
    modes = summary["modes"]
    for mode in MODES:
        if mode != "constant" and mode in modes and "constant" in modes:
            summary[f"{mode}_vs_constant"] = _versus_constant(modes, mode)
    return summary


# Metrics this close are the same run rounded otherwise: the journal's own code, run in a
# later session, gave 2 of 24 of its 1,000-seed runs back differing in the last digit only.
ROUNDING_REL_TOL = 1e-9


@dataclass(frozen=True)
class Reproduction:
    """A journaled run run again by this code: which metrics differ (none: reproduced), and
    which only in their last digits (floating-point rounding, no change of behaviour)."""

    seed: int
    mode: str
    journal_code: str
    differences: dict[str, tuple[float, float]]
    rounding: dict[str, tuple[float, float]]


def reproduce(
    journal: Journal, count: int, jobs: int = 1, progress: Callable[[int, int], None] | None = None
) -> list[Reproduction]:
    """Run `count` of the journal's runs again and compare every metric: the runs the
    report's extremes come from (least margin and true distance per mode), then a seeded
    random sample. Lockstep runs are deterministic, so the same code gives the same numbers
    up to rounding; this shows whether code changed since the journal changes what a
    scenario computes."""
    entries = journal.entries()
    chosen = _extremes(entries)
    rest = sorted(set(entries) - set(chosen))
    rng = np.random.default_rng(0)
    chosen += [rest[i] for i in rng.permutation(len(rest))]
    work = [(seed, mode, journal.config) for seed, mode in chosen[:count]]
    reproductions = []
    for result in ordered_map(_run, work, jobs):
        code, old = entries[(result.seed, result.mode)]
        changed = _differences(old, result)
        rounding = {k: v for k, v in changed.items() if _rounding_only(*v)}
        differences = {k: v for k, v in changed.items() if k not in rounding}
        reproductions.append(Reproduction(result.seed, result.mode, code, differences, rounding))
        if progress is not None:
            progress(len(reproductions), len(work))
    return reproductions


def _extremes(entries: dict) -> list[tuple[int, str]]:
    keys = []
    for mode in sorted({m for _, m in entries}):
        runs = [r for (_, m), (_, r) in entries.items() if m == mode]
        for metric in ("min_margin_m", "min_true_distance_moving_m"):
            worst = min(runs, key=lambda r: getattr(r, metric))
            if (worst.seed, mode) not in keys:
                keys.append((worst.seed, mode))
    return keys


def _differences(old: ScenarioResult, new: ScenarioResult) -> dict[str, tuple[float, float]]:
    before, after = _metrics(old), _metrics(new)
    return {k: (before[k], after[k]) for k in before
            if before[k] != after[k] and not _not_journaled(before[k])}  # fmt: skip


def _rounding_only(old, new) -> bool:
    floats = isinstance(old, float) and isinstance(new, float)
    return floats and math.isclose(old, new, rel_tol=ROUNDING_REL_TOL, abs_tol=1e-12)


def _not_journaled(value) -> bool:
    """A metric added after the journal was written (NaN), which there is nothing to compare to."""
    return isinstance(value, float) and math.isnan(value)


def _journaled(aggregate: Callable, values: list[float]) -> float:
    """The aggregate over the runs that measured a metric (NaN: journaled before it was)."""
    measured = [v for v in values if not math.isnan(v)]
    return float(aggregate(measured)) if measured else math.nan


def _reduction(modes: dict, mode: str, stop_time: Callable[[dict], float]) -> float:
    baseline = stop_time(modes["constant"])
    return 1.0 - stop_time(modes[mode]) / baseline if baseline > 0 else 0.0


def _versus_constant(modes: dict, mode: str) -> dict:
    reduction = _reduction(modes, mode, lambda m: m["mean_stop_time_s"])
    ratio = modes[mode]["cycle_time_ratio"]
    return {
        "stop_time_reduction": reduction,
        # The same without the fail-safe stops (people lost from view, stale or invalid
        # input), which the constant mode's wider nu*S holds more of: S against S alone.
        "stop_time_reduction_on_separation": _reduction(
            modes, mode, lambda m: m["mean_stop_time_s"] - m["mean_stop_fail_safe_s"]
        ),
        # Counting a crawl (applied k under 0.01) as stopped: the ideal bound, which decides
        # on the true distance, holds a robot just outside S creeping at k of 1e-4.
        "near_stop_time_reduction": _reduction(modes, mode, lambda m: m["mean_near_stop_time_s"]),
        "goal_stop_time_reduction": GOAL_STOP_REDUCTION,
        "stop_time_goal_met": reduction >= GOAL_STOP_REDUCTION,
        f"{mode}_cycle_time_ratio": ratio,
        "goal_cycle_time_ratio": GOAL_CYCLE_RATIO,
        "cycle_time_goal_met": ratio <= GOAL_CYCLE_RATIO,
    }


def write_report(
    results: list[ScenarioResult], summary: dict, out: Path, config: ScenarioConfig,
    note: Callable[[str], None] | None = None,
) -> list[Path]:  # fmt: skip
    """Write summary.json, report.md and the figures the runs allow; return what was written.

    Figs. 15 and 17 need a FIS run, fig. 18 a FIS and a constant run of one seed; `note`
    hears of runs done again for them (a journal keeps no time series)."""
    out.mkdir(parents=True, exist_ok=True)
    runs = [_metrics(r) for r in results]
    (out / "summary.json").write_text(
        json.dumps({**summary, "runs": runs}, indent=2, default=_json_number) + "\n"
    )
    (out / "report.md").write_text(_markdown(summary))
    written = [out / "summary.json", out / "report.md"]
    example = _example(results)
    if example and not example[0].series.t:  # taken from a journal: run again
        if note is not None:
            runs_again = ", ".join(f"seed {r.seed} ({r.mode})" for r in example)
            note(f"the figures need time series, which the journal does not keep: running "
                 f"{runs_again} again")  # fmt: skip
        example = tuple(run_scenario(r.seed, r.mode, config) for r in example)
    if example:
        written += [out / "fig15_alpha_temperature.png", out / "fig17_separation_fis.png"]
        _plot_alpha(example[0], written[-2])
        _plot_separation(example[0], written[-1])
    if len(example) == 2:
        written.append(out / "fig18_stop_zones.png")
        _plot_stop_zones(example, written[-1])
    return written


def _json_number(value):
    if isinstance(value, float | np.floating):
        return None if not math.isfinite(value) else float(value)
    raise TypeError(f"not serialisable: {type(value)}")


def _markdown(summary: dict) -> str:
    lines = [
        "# Closed-loop scenarios",
        "",
        f"{summary['scenarios']} randomised lockstep scenarios of {summary['duration_s']:.0f} s "
        f"(worker walks in, works at the table with tools near the robot, walks out; decoys "
        f"at random), the whole pipeline in process. With nobody in the cell the robot does "
        f"{summary['cycles_without_person']:.2f} task cycles in that time.",
        "",
        "| mode | runs | violations | contacts | min d-S m | min true d-S m | max d over "
        "truth m | min true distance moving m | stop s | of it fail-safe s | of it d below "
        "the floor s | k < 0.01 s | reduced s | cycles | cycle time ratio |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for mode, m in summary["modes"].items():
        lines.append(
            f"| {mode} | {m['runs']} | {m['separation_violations']} | {m['contacts']} | "
            f"{m['min_margin_m']:.3f} | {m['min_true_margin_m']:.3f} | "
            f"{m['max_distance_overestimate_m']:.3f} | {m['min_true_distance_moving_m']:.3f} | "
            f"{m['mean_stop_time_s']:.2f} | {m['mean_stop_fail_safe_s']:.2f} | "
            f"{m['mean_stop_below_floor_s']:.2f} | {m['mean_near_stop_time_s']:.2f} | "
            f"{m['mean_reduced_time_s']:.2f} | "
            f"{m['mean_cycles']:.2f} | {m['cycle_time_ratio']:.2f} |"
        )
    lines += [
        "",
        "Violations count the robot moving on an override whose measurement had d < S (or "
        "older than T_R plus a control period); min true d-S is the same margin against the "
        "simulator's true distance at that capture (S at its floor where perception saw "
        "nobody), so perception's error shows in it (Z_S covers up to 0.10 m of it); the "
        "true distance while moving is sampled at every control period, braking included.",
    ]
    versus = summary.get("fis_vs_constant")
    if versus:
        lines += [
            "",
            f"Stop time, FIS against constant S: {100 * versus['stop_time_reduction']:.1f} % "
            f"lower (goal {100 * GOAL_STOP_REDUCTION:.0f} %: "
            f"{'met' if versus['stop_time_goal_met'] else 'NOT met'}). Cycle time with the FIS "
            f"{versus['fis_cycle_time_ratio']:.2f}x the cycle with nobody present (goal "
            f"{GOAL_CYCLE_RATIO}x: {'met' if versus['cycle_time_goal_met'] else 'NOT met'}). "
            f"Leaving the fail-safe stops out (people lost from view, stale or invalid "
            f"input), the stop time on d <= S alone is "
            f"{100 * versus['stop_time_reduction_on_separation']:.1f} % lower; counting a "
            f"crawl (k < 0.01) as stopped, {100 * versus['near_stop_time_reduction']:.1f} % "
            f"lower.",
        ]
        fis, constant = summary["modes"]["fis"], summary["modes"]["constant"]
        if fis["runs_with_stop_below_floor"] == fis["runs"]:  # over the same runs as the rest
            need = (1.0 - GOAL_STOP_REDUCTION) * constant["mean_stop_time_s"]
            lines[-1] += (
                f" Of the FIS's {fis['mean_stop_time_s']:.2f} s of stop time a run, "
                f"{fis['mean_stop_below_floor_s']:.2f} s were on a distance below S's floor "
                f"B + C + Z_S + Z_R, where no risk factor lets the robot move; the goal "
                f"allows {need:.2f} s."
            )
    ideal = summary.get("ideal_vs_constant")
    if ideal:
        lines += [
            "",
            f"The ideal bound (true distance, S at its floor B + C + Z_S + Z_R): stop time "
            f"{100 * ideal['stop_time_reduction']:.1f} % lower than constant S "
            f"({100 * ideal['near_stop_time_reduction']:.1f} % counting a crawl at k < 0.01 "
            f"as stopped, which it holds a robot just outside S to), cycle time "
            f"{ideal['ideal_cycle_time_ratio']:.2f}x: the least stop time in these scenarios "
            f"of any monitor with eq. 2, these terms and this k(d) that never overestimates "
            f"the distance.",
        ]
    floor = summary.get("floor_vs_constant")
    if floor:
        lines += [
            "",
            f"The floor analysis (perception and the FIS monitor with alpha held at 0, S at "
            f"its floor; no monitor, eq. 2 needs the velocity terms): stop time "
            f"{100 * floor['stop_time_reduction']:.1f} % lower than constant S, cycle time "
            f"{floor['floor_cycle_time_ratio']:.2f}x. Between it and the FIS is what the "
            f"velocity terms cost, between it and the ideal bound what perception costs.",
        ]
    lines += _predict_lines(summary)
    return "\n".join(lines) + "\n"


def _predict_lines(summary: dict) -> list[str]:
    """The predict mode's line of the report, beside the FIS alone when the runs hold it."""
    modes = summary["modes"]
    if "predict" not in modes:
        return []
    predict = modes["predict"]
    text = (f"The predict mode (the FIS with the reach predictor in the loop): a predicted "
            f"reach lowered the override {predict['mean_prediction_slowed_s']:.2f} s a run on "
            f"average; {_outcome(predict, summary.get('predict_vs_constant'))}.")  # fmt: skip
    if "fis" in modes:
        text += f" The FIS alone: {_outcome(modes['fis'], summary.get('fis_vs_constant'))}."
    return ["", text]


def _outcome(m: dict, versus: dict | None) -> str:
    """A mode's stop time (against constant S, when known), cycles and true margins."""
    reduction = (
        ""
        if versus is None
        else (f"stop time {100 * versus['stop_time_reduction']:.1f} % lower than constant S, ")
    )
    return (f"{reduction}{m['mean_stop_time_s']:.2f} s stopped, {m['mean_cycles']:.3f} "
            f"cycles, least true distance while moving {m['min_true_distance_moving_m']:.3f} "
            f"m, least true d-S {m['min_true_margin_m']:.3f} m")  # fmt: skip


def _example(results: list[ScenarioResult]) -> tuple[ScenarioResult, ...]:
    """The FIS run to plot and the constant run of its seed: the first seed with both, else
    the first FIS run alone, else nothing."""
    fis = {r.seed: r for r in results if r.mode == "fis"}
    constant = {r.seed: r for r in results if r.mode == "constant"}
    both = sorted(fis.keys() & constant.keys())
    if both:
        return fis[both[0]], constant[both[0]]
    return (fis[min(fis)],) if fis else ()


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_alpha(run: ScenarioResult, path: Path) -> None:
    plt = _pyplot()
    s = run.series
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    top.plot(s.t, s.alpha_old, label="alpha_old (no temperature)", color="tab:gray")
    top.plot(s.t, s.alpha, label="alpha_new (with temperature)", color="tab:red")
    top.set_ylabel("alpha")
    top.legend(fontsize=8)
    bottom.plot(s.t, s.temperature, color="tab:orange")
    bottom.axhspan(30, 40, color="tab:orange", alpha=0.1)
    bottom.set_ylabel("closest point, deg C")
    bottom.set_xlabel("time, s")
    top.set_title(f"Fig. 15: risk factor with and without temperature (seed {run.seed})")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _plot_separation(run: ScenarioResult, path: Path) -> None:
    plt = _pyplot()
    s = run.series
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    top.plot(s.t, s.distance, label="d (measured)", color="black")
    top.plot(s.t, s.true_distance, label="true distance", color="tab:green", linewidth=0.8)
    top.plot(s.t, s.separation, label="S", color="tab:red")
    top.plot(s.t, s.warning, label="nu*S", color="tab:orange", linestyle="--")
    top.set_ylabel("m")
    top.set_ylim(0, 2.5)
    top.legend(fontsize=8, ncol=4)
    bottom.plot(s.t, s.k_decided, label="k (FIS)", color="tab:blue")
    bottom.plot(s.t, s.k_applied, label="k applied", color="tab:purple", linewidth=0.8)
    bottom.set_ylabel("k")
    bottom.set_xlabel("time, s")
    bottom.legend(fontsize=8)
    top.set_title(f"Fig. 17: separation and speed override, FIS mode (seed {run.seed})")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _plot_stop_zones(runs: tuple[ScenarioResult, ScenarioResult], path: Path) -> None:
    plt = _pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for axis, run in zip(axes, runs, strict=True):
        s = run.series
        stopped = np.array(s.k_applied) == 0.0
        axis.fill_between(s.t, 0, 2.5, where=stopped, color="tab:red", alpha=0.15,
                          step="post", label="robot stopped")  # fmt: skip
        axis.plot(s.t, s.distance, color="black", label="d")
        axis.plot(s.t, s.separation, color="tab:red", label="S")
        axis.set_ylim(0, 2.5)
        axis.set_ylabel("m")
        axis.set_title(f"{run.mode}: stopped {run.stop_time_s:.1f} s of {run.duration_s:.0f} s",
                       fontsize=9)  # fmt: skip
        axis.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time, s")
    figure.suptitle(f"Fig. 18: where each mode stops the robot (seed {runs[0].seed})")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
