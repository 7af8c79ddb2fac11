"""Simulated reach data sets, training on them, and the evaluation report (figs. 10-12).

Consumes UE ADL trial files or procedural seeds; produces frame tables (cached under
`cache_dir`, keyed by the source, the voxel grid and the label settings, so a second
evaluation reuses the rendering), models, and the report: a JSON file and PNG plots of
accuracy against the normalised distance ratio (fig. 10), time per stage (fig. 11) and
accuracy and prediction time against the number of trees (fig. 12).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from services.predictor.dataset import FrameTable, build_dataset, frame_table, retimed
from services.predictor.evaluation import (
    RATIOS,
    TrialResult,
    accuracy_by_label,
    accuracy_by_ratio,
    box_reaches_from_half_time,
    trial_results,
)
from services.predictor.features import FeatureConfig
from services.predictor.labelling import NO_REGION, LabelConfig
from services.predictor.model import RegionModel
from services.predictor.predictor import RegionPredictor
from services.predictor.recording import Recording
from services.predictor.training import TrainConfig, calibration_folds, fit_forest, train_model
from services.workcell_sim.mocap import list_trials
from tools.parallel import ordered_map
from tools.reach_data.simulate import (
    SimulatedRecorder,
    procedural_episode,
    record_ue_adl,
    view_suffix,
)

log = logging.getLogger(__name__)
PIPELINE_VERSION = 4  # bump when the simulator or perception changes what a table holds
TREE_COUNTS = (10, 25, 50, 100, 200)
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class Source:
    """One recording to make: a UE ADL trial file or a procedural seed."""

    kind: str  # "ue_adl" or "procedural"
    path: str = ""
    seed: int = 0
    duration_s: float = 40.0
    mirrored: bool = False  # a UE ADL trial seen in a mirror (training data of the other hand)
    scale: float = 1.0  # a UE ADL trial by a person this much larger (training data)
    tempo: float = 1.0  # ... moving this much faster (training data; retimed, not re-rendered)
    yaw_deg: float = 0.0  # ... standing turned this much (training data)

    @property
    def name(self) -> str:
        if self.kind == "ue_adl":
            suffix = view_suffix(self.mirrored, self.scale, self.tempo, self.yaw_deg)
            return Path(self.path).stem + suffix
        return f"seed{self.seed:05d}"

    @property
    def rendered(self) -> Source:
        """The source whose rendering this one is made from."""
        return replace(self, tempo=1.0)


class View(NamedTuple):
    """How a UE ADL trial is replayed: mirrored, by a person `scale` times as large,
    `tempo` times as fast, standing turned by `yaw_deg`."""

    mirrored: bool = False
    scale: float = 1.0
    tempo: float = 1.0
    yaw_deg: float = 0.0


def scaled_views(scales: Sequence[float]) -> list[View]:
    """The trial as recorded and mirrored, by a person of each of `scales` times the size."""
    return [View(mirrored, scale=s) for s in scales for mirrored in (False, True)]


AS_RECORDED = (View(),)
# Training copies of every UE ADL trial. Each trial also by a person of the other handedness,
# and by people 8 % and 15 % smaller and larger (the 8 % ones either way of the mirror, the
# 15 % ones both): three people teach a forest little about a fourth of another size and
# stance. The four UE ADL participants' shoulders are 0.25-0.34 m apart (cluster centres),
# within 15 % of their mean, about the spread of adult shoulder breadth.
AUGMENTED_VIEWS = (
    View(),
    View(mirrored=True),
    View(scale=0.92),
    View(True, 1.08),
    *scaled_views((0.85, 1.15)),
)


def turned_views(turns_deg: Sequence[float]) -> list[View]:
    """The trial as recorded and mirrored, by a person standing turned by each angle."""
    return [View(mirrored, yaw_deg=a) for a in turns_deg for mirrored in (False, True)]


def retimed_views(views: Sequence[View], tempos: Sequence[float]) -> list[View]:
    """The views of the trial at its own size (mirrored or not) at each of `tempos`."""
    return [v._replace(tempo=t) for t in tempos for v in views if v.scale == 1.0]


def ue_adl_sources(
    root: str | Path, participants: Sequence[str], views: Sequence[View] = AS_RECORDED
) -> list[Source]:
    """The task trials of `participants`, each in every one of `views`."""
    trials = [t for t in list_trials(Path(root), list(participants)) if not t.is_static]
    if not trials:
        raise FileNotFoundError(f"no UE ADL trials of {', '.join(participants)} under {root}")
    return [Source("ue_adl", str(t.path), mirrored=v.mirrored, scale=v.scale, tempo=v.tempo,
                   yaw_deg=v.yaw_deg)
            for t in trials if t.task is not None for v in views]  # fmt: skip


def procedural_sources(seeds: Sequence[int], duration_s: float = 40.0) -> list[Source]:
    return [Source("procedural", seed=s, duration_s=duration_s) for s in seeds]


def content_digest(path: str) -> str:
    st = Path(path).stat()
    return _digest(path, st.st_size, st.st_mtime_ns)


@functools.cache
def _digest(path: str, size: int, mtime_ns: int) -> str:  # read again if the file changes
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()


def cache_key(source: Source, features: FeatureConfig, labelling: LabelConfig) -> str:
    stamp = ""
    fields = asdict(source)
    if source.kind == "ue_adl":
        fields["path"] = str(Path(source.path).resolve())  # the same file by any path
        stamp = content_digest(fields["path"])  # not its times: a copy of the data is the data
    for name, default in (("mirrored", False), ("scale", 1.0), ("tempo", 1.0), ("yaw_deg", 0.0)):
        if fields[name] == default:
            del fields[name]  # keys made before the field existed stay valid
    text = json.dumps(
        [PIPELINE_VERSION, fields, stamp, features.occupancy_settings(), asdict(labelling)],
        sort_keys=True,
    )
    return hashlib.sha1(text.encode()).hexdigest()[:12]


_RECORDER: SimulatedRecorder | None = None


def record(source: Source, labelling: LabelConfig | None = None) -> Recording:
    global _RECORDER  # one simulated cell (and background model) per worker process
    if _RECORDER is None:
        _RECORDER = SimulatedRecorder()
    if source.kind == "ue_adl":
        return record_ue_adl(
            _RECORDER, source.path, labelling, mirrored=source.mirrored, scale=source.scale,
            yaw_deg=source.yaw_deg,
        )  # fmt: skip
    return _RECORDER.record(procedural_episode(source.seed, source.duration_s))


def _make_table(args: tuple[Source, FeatureConfig, LabelConfig, str]) -> str:
    source, features, labelling, path = args
    table = frame_table(record(source, labelling), features, labelling)
    table.save(path)
    return path


def frame_tables(
    sources: list[Source],
    features: FeatureConfig,
    labelling: LabelConfig,
    cache_dir: Path,
    jobs: int = 1,
    progress: Progress | None = None,
) -> list[FrameTable]:
    """Tables of every source, rendered and perceived where the cache does not have them."""
    paths = {
        s: cache_dir / s.kind / f"{s.name}-{cache_key(s, features, labelling)}.npz"
        for s in dict.fromkeys(source.rendered for source in sources)
    }
    todo = [(s, features, labelling, str(p)) for s, p in paths.items() if not p.exists()]
    done = len(paths) - len(todo)
    if progress is not None:
        progress(done, len(paths))
    for _ in ordered_map(_make_table, todo, jobs):
        done += 1
        if progress is not None:
            progress(done, len(paths))
    rendered = {s: FrameTable.load(p) for s, p in paths.items()}
    return [retimed(rendered[s.rendered], s.tempo, features.frame_period_s) for s in sources]


# --- measurements ---------------------------------------------------------------------------
def predictor_stage_ms(model: RegionModel, source: Source, frames: int = 150) -> dict[str, float]:
    """Mean time per predictor stage, the online path, over a recording's frames."""
    recording = record(source)
    predictor = RegionPredictor(model)
    sums: dict[str, list[float]] = {}
    for i in range(min(frames, recording.n_frames)):
        prediction = predictor.update(float(recording.stamps_s[i]), recording.points_at(i))
        if prediction is not None:
            for stage, ms in prediction.stage_ms.items():
                sums.setdefault(stage, []).append(ms)
    return {stage: float(np.mean(v)) for stage, v in sums.items()}


def perception_stage_ms(tables: list[FrameTable]) -> dict[str, float]:
    stages: dict[str, list[float]] = {}
    for table in tables:
        for stage, ms in table.meta.get("perception_stage_ms", {}).items():
            stages.setdefault(stage, []).append(ms)
    return {stage: float(np.mean(v)) for stage, v in stages.items()}


def tree_sweep(
    train: list[FrameTable],
    test: list[FrameTable],
    features: FeatureConfig,
    labelling: LabelConfig,
    config: TrainConfig,
    no_region_weight: float = 1.0,
    counts: Sequence[int] = TREE_COUNTS,
) -> list[dict]:
    """Accuracy at 50 % and the compiled forest's time per prediction against the trees."""
    dataset = build_dataset(train, features)
    rows = np.arange(len(dataset.labels))
    probe = build_dataset(test, features).features[:300]
    sweep = []
    for trees in counts:
        forest = fit_forest(dataset, rows, TrainConfig(**{**asdict(config), "trees": trees}))
        model = RegionModel(forest, features, labelling, no_region_weight)
        curve = accuracy_by_ratio(trial_results(model, test))
        forest.warm_up()
        start = time.perf_counter()
        for x in probe:
            forest.predict_proba(x)
        per_ms = (time.perf_counter() - start) * 1e3 / max(len(probe), 1)
        sweep.append(
            {
                "trees": trees,
                "accuracy_at_50pct": curve.get("0.5"),
                "accuracy_at_40pct": curve.get("0.4"),
                "prediction_ms": per_ms,
            }
        )
    return sweep


def participant_scores(results: list[TrialResult]) -> dict[str, dict]:
    by_participant: dict[str, list[TrialResult]] = {}
    for r in results:
        by_participant.setdefault(r.meta.get("participant", "sim"), []).append(r)
    return {p: scores(rs) for p, rs in sorted(by_participant.items())}


def scores(results: list[TrialResult]) -> dict:
    curve = accuracy_by_ratio(results)
    return {
        "trials": len(results),
        "accuracy_at_40pct": curve.get("0.4"),
        "accuracy_at_50pct": curve.get("0.5"),
        "accuracy_by_ratio": curve,
        "accuracy_at_50pct_by_label": accuracy_by_label(results, 0.5),
        "box_reaches_from_half_time": box_reaches_from_half_time(results),
    }


def score_lines(scores: dict, results: list[TrialResult]) -> list[str]:
    """`scores` in words: the motions into a box and to no region apart, then as the demo's
    summary scores them."""
    boxes = [r for r in results if r.truth != NO_REGION]
    idle = [r for r in results if r.truth == NO_REGION]

    def at(part: list[TrialResult], ratio: str) -> str:
        value = accuracy_by_ratio(part).get(ratio)
        return "-" if value is None else f"{100 * value:.1f} %"

    halfway = scores["box_reaches_from_half_time"]
    share = "-" if halfway["accuracy"] is None else f"{100 * halfway['accuracy']:.1f} %"
    return [
        f"{len(results)} motions: {len(boxes)} reaches into a box, {len(idle)} to no region",
        f"right from 40 % / 50 % of the motion (by distance): {at(results, '0.4')} / "
        f"{at(results, '0.5')} (into a box {at(boxes, '0.5')}, to no region {at(idle, '0.5')} "
        "at 50 %)",
        f"reaches into a box right at their first prediction half-way through by time (the "
        f"demo summary's scoring): {halfway['right']} of {halfway['reaches']}, {share}",
    ]


# --- the report -----------------------------------------------------------------------------
def evaluate(
    train_tables: list[FrameTable],
    test_tables: list[FrameTable],
    features: FeatureConfig,
    labelling: LabelConfig,
    config: TrainConfig,
    timing_source: Source,
    *,
    sweep: bool = True,
    info: dict | None = None,
) -> tuple[RegionModel, dict]:
    model, training = train_model(
        train_tables,
        features,
        labelling,
        TrainConfig(**{**asdict(config), "test_fraction": 0.0}),
        info,
        folds=calibration_folds(train_tables),
    )
    results = trial_results(model, test_tables)
    report = {
        "features": features.to_dict(),
        "labelling": asdict(labelling),
        "training": training,
        "test": scores(results),
        "participants": participant_scores(results),
        "stage_ms": {
            **perception_stage_ms(test_tables),
            **predictor_stage_ms(model, timing_source),
        },
        "ratios": list(RATIOS),
        **(info or {}),
    }
    if sweep:
        report["trees"] = tree_sweep(
            train_tables, test_tables, features, labelling, config, model.no_region_weight
        )
    return model, report


def write_report(report: dict, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    (out / "evaluation.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "report.md").write_text(markdown(report))
    return [out / "evaluation.json", out / "report.md", *plot_report(report, out)]


def _leaves(training: dict) -> str:
    leaf = training.get("min_samples_leaf")
    return "" if leaf is None else f" with leaves of at least {leaf} frames"


def markdown(report: dict) -> str:
    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}"

    training = report["training"]
    people = ", ".join(report.get("train_participants", []))
    if people and report.get("augmented_training_trials"):
        people += ", each trial also mirrored and rescaled"
    turns = report.get("training_turns_deg") or []
    if people and turns:
        people += ", and turned by " + ", ".join(f"{a:g}" for a in turns) + " deg"
    lines = [
        "# Reach-region prediction: evaluation", "",
        f"Data: {report.get('data')}; trained on {training['frames']} frames of "
        f"{training['trials']} trials{f' ({people})' if people else ''}, "
        f"{training['trees']} trees{_leaves(training)}, "
        f"weight on P(-1) {training['no_region_weight']}.", "",
        "| test participant | trials | correct from the first 40 % | 50 % |", "|---|---|---|---|",
    ]  # fmt: skip
    for name, part in report["participants"].items():
        lines.append(f"| {name} | {part['trials']} | {pct(part['accuracy_at_40pct'])} | "
                     f"{pct(part['accuracy_at_50pct'])} |")  # fmt: skip
    lines += ["", "Correct at 50 % by true label: "
              + ", ".join(f"{k}: {pct(v)}" for k, v in report["test"]
                          ["accuracy_at_50pct_by_label"].items()), ""]  # fmt: skip
    halfway = report["test"].get("box_reaches_from_half_time")
    if halfway:
        lines += [f"Reaches into a box right at their first prediction half-way through by time "
                  f"(the demo summary's scoring): {halfway['right']} of {halfway['reaches']}, "
                  f"{pct(halfway['accuracy'])} %.", ""]  # fmt: skip
    lines += ["| stage | ms per frame |", "|---|---|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in report["stage_ms"].items()]
    if "trees" in report:
        lines += ["", "| trees | correct at 40 % | at 50 % | ms per prediction |",
                  "|---|---|---|---|"]  # fmt: skip
        lines += [f"| {s['trees']} | {pct(s['accuracy_at_40pct'])} | "
                  f"{pct(s['accuracy_at_50pct'])} | {s['prediction_ms']:.4f} |"
                  for s in report["trees"]]  # fmt: skip
    return "\n".join(lines) + "\n"


def plot_report(report: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    figure, axis = plt.subplots(figsize=(6, 4))
    for name, part in report["participants"].items():
        curve = part["accuracy_by_ratio"]
        axis.plot([float(k) for k in curve], [100 * v for v in curve.values()], "o-", label=name)
    axis.axhline(90, color="grey", ls=":", lw=1)
    axis.axhline(80, color="grey", ls=":", lw=1)
    axis.set(
        xlabel="normalised distance ratio of the reach",
        ylabel="correct (%)",
        ylim=(0, 102),
        title="Accuracy against the progress of the motion (fig. 10)",
    )
    axis.legend()
    paths.append(_save(figure, out / "accuracy_by_ratio.png"))

    figure, axis = plt.subplots(figsize=(6, 4))
    stages = report["stage_ms"]
    axis.barh(list(stages), list(stages.values()))
    axis.set(xlabel="ms per frame (mean)", title="Time per stage (fig. 11)")
    paths.append(_save(figure, out / "stage_times.png"))

    if "trees" in report:
        figure, axis = plt.subplots(figsize=(6, 4))
        trees = [s["trees"] for s in report["trees"]]
        axis.plot(
            trees,
            [100 * s["accuracy_at_50pct"] for s in report["trees"]],
            "o-",
            label="correct at 50 % (%)",
        )
        axis.set(
            xlabel="trees",
            ylabel="correct at 50 % (%)",
            ylim=(0, 102),
            title="Accuracy and prediction time against trees (fig. 12)",
        )
        twin = axis.twinx()
        twin.plot(trees, [s["prediction_ms"] for s in report["trees"]], "s--", color="C1")
        twin.set_ylabel("ms per prediction (compiled forest)", color="C1")
        paths.append(_save(figure, out / "trees.png"))
    return paths


def _save(figure, path: Path) -> Path:
    import matplotlib.pyplot as plt

    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path
