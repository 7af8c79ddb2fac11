"""python -m services.predictor: predicts which parts box the worker's hand is reaching for.

Consumes hrc/{cell}/perception/humans and hrc/{cell}/robot/state; produces
hrc/{cell}/prediction/region: the probability of every region (-1: no region), the most
probable one and the predicted region closest to the robot (F-PREMO eq. 2). Without a usable
--model it says so in its status and publishes nothing.

Offline commands (each has --help; their feature settings come from the same HRC_ROI_MIN_M,
HRC_VOXEL_M, HRC_K0, ... variables as the service's):
    record         record a training session from the bus (clusters and start marks)
    train          recordings -> dataset (semi-automatic labels) -> model, with a summary
    evaluate       accuracy against the progress of the reach, time per stage, trees:
                   on UE ADL motion capture (--ue-adl) or procedural simulated reaches
    default-model  the model for the default simulated cell (make demo runs it if missing)
    score          a model's accuracy on procedural simulated episodes it did not learn from,
                   also scored as the demo's summary scores the live predictions
"""

from __future__ import annotations

from common.signals import exit_cleanly_on_signals

exit_cleanly_on_signals()

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

import zenoh  # noqa: E402

from common.runtime import configure_logging, run_service  # noqa: E402
from common.settings import load_settings, seconds_argument  # noqa: E402
from services.predictor.features import FeatureConfig  # noqa: E402
from services.predictor.labelling import LabelConfig  # noqa: E402
from services.predictor.service import SERVICE, Predictor  # noqa: E402
from services.predictor.settings import DEFAULT_MODEL, PredictorSettings  # noqa: E402

PROG = "python -m services.predictor"
COMMANDS = ("record", "train", "evaluate", "default-model", "score")
# From 40 episodes the model names 72 % of reaches into a box half-way through by time, from
# 12 (the default before) 52 % (`score`, seeds 2000-2019): 6 minutes to make on 2 cores, not 1.3.
DEFAULT_EPISODES = 40
EPISODE_S = 40.0
SCORE_FIRST_SEED = 2000  # beyond the seeds default-model and evaluate learn from


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in COMMANDS:
        return offline(args)
    if args and not args[0].startswith("-"):  # the service takes options only: a mistyped command
        sys.stderr.write(f"{PROG}: error: no command {args[0]!r}: one of {', '.join(COMMANDS)}, "
                         "or options alone to run the service\n")  # fmt: skip
        return 2
    settings = load_settings(PredictorSettings, args, PROG, __doc__ or "")
    return run_service(SERVICE, settings, Predictor)


# --- offline commands -----------------------------------------------------------------------
def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    commands = top.add_subparsers(dest="command", required=True)

    record = commands.add_parser("record", help="record clusters and start marks from the bus")
    record.add_argument("--out", type=Path, required=True, help="recording file (.npz)")
    record.add_argument("--duration", type=seconds_argument, default=60.0, help="seconds to record")
    record.add_argument(
        "--keyboard", action="store_true", help="mark starts by typing a region number and Enter"
    )
    # The session's settings: these flags over the HRC_* variables the services read.
    record.add_argument("--cell", default=None, help="cell id (default: HRC_CELL or cell1)")
    record.add_argument(
        "--connect", default=None, help="zenoh endpoints, comma-separated (HRC_CONNECT)"
    )
    record.add_argument("--mode", choices=("client", "peer"), default=None, help="(HRC_MODE)")
    record.add_argument("--user", default=None, help="router user (HRC_USER)")
    record.add_argument(
        "--password-file", type=Path, default=None, help="router password file (HRC_PASSWORD_FILE)"
    )

    train = commands.add_parser("train", help="recordings to a model")
    train.add_argument("recordings", nargs="+", type=Path, help="recording files (.npz)")
    train.add_argument("--out", type=Path, default=DEFAULT_MODEL, help="model file to write")
    _training_options(train)

    evaluate = commands.add_parser("evaluate", help="train and evaluate, with plots and JSON")
    evaluate.add_argument(
        "--ue-adl",
        type=Path,
        default=None,
        help="a folder laid out like the UE ADL database (ADL0NN/ folders)",
    )
    evaluate.add_argument(
        "--train", default="ADL001,ADL002,ADL003", help="participants to train on, comma-separated"
    )
    evaluate.add_argument("--test", default="ADL004", help="participants to test on")
    evaluate.add_argument(
        "--augment",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="with --ue-adl: train also on every training trial seen in a mirror (the other "
        "hand to the other side), by a person 8 %% smaller and, mirrored, 8 %% larger, and by "
        "people 15 %% smaller and larger, mirrored or not; "
        "test trials are only ever replayed as recorded",
    )
    evaluate.add_argument(
        "--tempos",
        type=_tempos,
        default=(),
        help="with --ue-adl: also train on the training trials (mirrored or not) replayed this "
        "many times as fast, comma-separated, e.g. 0.75,1.33 (retimed, not re-rendered)",
    )
    evaluate.add_argument(
        "--turns",
        type=_turns,
        default=(),
        help="with --ue-adl: also train on every training trial, as recorded and mirrored, by "
        "a person standing turned by each of these angles (degrees, anticlockwise seen from "
        "above), comma-separated, e.g. 10",
    )
    evaluate.add_argument(
        "--scales",
        type=_scales,
        default=(),
        help="with --ue-adl: also train on every training trial, as recorded and mirrored, by "
        "a person this many times the size, comma-separated, e.g. 0.8,1.2 (copies --augment "
        "already makes are not made twice)",
    )
    evaluate.add_argument(
        "--sim-episodes",
        type=int,
        default=50,
        help="without --ue-adl: procedural episodes (80 %% train, 20 %% test)",
    )
    evaluate.add_argument("--out", type=Path, default=Path("out/predictor/evaluation"))
    evaluate.add_argument("--no-sweep", action="store_true", help="skip the tree-count sweep")
    _training_options(evaluate)

    default = commands.add_parser("default-model", help="the model of the default cell")
    default.add_argument("--out", type=Path, default=DEFAULT_MODEL)
    default.add_argument(
        "--if-missing",
        action="store_true",
        help="do nothing if it exists and suits the predictor's settings",
    )
    default.add_argument(
        "--episodes",
        type=int,
        default=DEFAULT_EPISODES,
        help=f"procedural episodes of {EPISODE_S:.0f} s to record",
    )
    _training_options(default)
    default.set_defaults(test_fraction=0.0)  # the shipped model learns from every episode

    score = commands.add_parser(
        "score", help="a model's accuracy on simulated episodes it did not learn from"
    )
    score.add_argument("--model", type=Path, default=DEFAULT_MODEL,
                       help="the model to score (default: the service's)")  # fmt: skip
    score.add_argument("--episodes", type=_episodes, default=20,
                       help=f"procedural episodes of {EPISODE_S:.0f} s to score on")  # fmt: skip
    score.add_argument(
        "--first-seed",
        type=int,
        default=SCORE_FIRST_SEED,
        help="seed of the first episode (default-model learns from seeds 0 to its --episodes "
        "- 1, evaluate --sim-episodes from 1000 on)",
    )
    _rendering_options(score, jobs="processes for rendering")
    return top


def _episodes(text: str) -> int:
    return _count(text, "episodes")


def _numbers(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None


def _tempos(text: str) -> tuple[float, ...]:
    tempos = _numbers(text)
    if any(not 0.25 <= t <= 4.0 or t == 1.0 for t in tempos):
        raise argparse.ArgumentTypeError(f"tempos must be in [0.25, 4] and not 1: {text!r}")
    return tempos


def _scales(text: str) -> tuple[float, ...]:
    scales = _numbers(text)
    if any(not 0.5 <= s <= 2.0 or s == 1.0 for s in scales):
        raise argparse.ArgumentTypeError(f"scales must be in [0.5, 2] and not 1: {text!r}")
    return scales


def _turns(text: str) -> tuple[float, ...]:
    turns = _numbers(text)
    if any(not 0.0 < abs(a) <= 45.0 for a in turns):
        raise argparse.ArgumentTypeError(f"turns must be in [-45, 45] degrees and not 0: {text!r}")
    return turns


def _count(text: str, what: str) -> int:
    """A whole number of at least 1 from the command line, or a usage error naming `what`."""
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        raise argparse.ArgumentTypeError(f"{what}: a whole number of at least 1, not {text!r}")
    return count


def _max_features(text: str) -> str | int:
    return text if text in ("sqrt", "log2") else _count(text, "features per split (or sqrt, log2)")


def _frames_per_leaf(text: str) -> int:
    return _count(text, "frames per leaf")


def _training_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trees", type=int, default=100)
    p.add_argument("--max-depth", type=int, default=None)
    p.add_argument(
        "--min-samples-leaf",
        type=_frames_per_leaf,
        default=None,
        help="frames a leaf of a tree holds at least (default 5; 1: grown until pure)",
    )
    p.add_argument(
        "--max-features",
        type=_max_features,
        default=None,
        help="features tried at each split of a tree: sqrt (the default), log2 or a count",
    )
    p.add_argument(
        "--test-fraction",
        type=float,
        default=0.2,
        help="held-out trials for the summary (train only)",
    )
    p.add_argument(
        "--s-timer",
        type=float,
        default=LabelConfig.s_timer_s,
        help="seconds the hand must stay in the region to end a reach",
    )
    p.add_argument("--seed", type=int, default=0)
    _rendering_options(p, jobs="processes for rendering, cores for trees")


def _rendering_options(p: argparse.ArgumentParser, *, jobs: str) -> None:
    """What every command that renders simulated episodes takes."""
    p.add_argument("--jobs", type=int, default=2, help=jobs)
    p.add_argument(
        "--cache",
        type=Path,
        default=Path("out/predictor/cache"),
        help="frame tables of simulated recordings, reused between runs",
    )
    p.add_argument("--log-level", default="WARNING", type=str.upper,
                   choices=("DEBUG", "INFO", "WARNING", "ERROR"))  # fmt: skip


def offline(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    configure_logging(getattr(args, "log_level", "INFO"))
    try:
        return {
            "record": cmd_record,
            "train": cmd_train,
            "evaluate": cmd_evaluate,
            "default-model": cmd_default_model,
            "score": cmd_score,
        }[args.command](args)
    except (FileNotFoundError, ValueError) as error:
        print(f"{PROG} {args.command}: error: {error}", file=sys.stderr)
        return 2
    except zenoh.ZError as error:
        print(f"{PROG} {args.command}: error: cannot reach the router ({error})", file=sys.stderr)
        return 1


def service_features() -> FeatureConfig:
    """The feature settings the service would run with (its HRC_* variables), so a model made
    here is one it accepts."""
    return PredictorSettings().feature_config()


def _train_config(args: argparse.Namespace):
    from services.predictor.training import TrainConfig

    return TrainConfig(
        trees=args.trees,
        max_depth=args.max_depth,
        test_fraction=args.test_fraction,
        seed=args.seed,
        jobs=args.jobs,
        **_given(max_features=args.max_features, min_samples_leaf=args.min_samples_leaf),
    )


def _given(**options: object) -> dict[str, object]:
    """The options set on the command line; the others keep TrainConfig's defaults."""
    return {name: value for name, value in options.items() if value is not None}


def cmd_record(args: argparse.Namespace) -> int:
    from common.session import open_session
    from common.settings import ServiceSettings
    from services.predictor.recorder import record_session

    flags = {
        "cell": args.cell,
        "connect": None if args.connect is None else [e for e in args.connect.split(",") if e],
        "mode": args.mode,
        "user": args.user,
        "password_file": args.password_file,
    }
    settings = ServiceSettings(**{k: v for k, v in flags.items() if v is not None})

    def progress(elapsed: float, total: float, frames: int, marks: int) -> None:
        sys.stderr.write(
            f"\rrecording {elapsed:5.1f}/{total:.0f} s: {frames} frames, {marks} start marks "
        )

    with open_session(settings) as session:
        recording = record_session(
            session,
            settings.cell,
            args.duration,
            args.out,
            keyboard=args.keyboard,
            progress=progress,
        )
    sys.stderr.write("\n")
    print(f"{args.out}: {recording.n_frames} frames, {len(recording.marks)} start marks")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from services.predictor.dataset import frame_table
    from services.predictor.recording import Recording
    from services.predictor.training import calibration_folds, train_model
    from tools.progress import print_progress

    features, labelling = service_features(), LabelConfig(s_timer_s=args.s_timer)
    tables = []
    for i, path in enumerate(args.recordings):
        tables.append(frame_table(Recording.load(path), features, labelling))
        print_progress(i + 1, len(args.recordings), "recordings")
    info = {"recordings": [str(p) for p in args.recordings]}
    folds = calibration_folds(tables) if len(tables) > 1 else None
    model, report = train_model(tables, features, labelling, _train_config(args), info, folds)
    model.save(args.out)
    print(json.dumps(report, indent=2))
    print(f"model written to {args.out}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from tools.progress import print_progress
    from tools.reach_data import report as reports

    features, labelling = service_features(), LabelConfig(s_timer_s=args.s_timer)
    config = _train_config(args)

    def tables(sources, label):
        return reports.frame_tables(
            sources,
            features,
            labelling,
            args.cache,
            args.jobs,
            lambda d, t: print_progress(d, t, label),
        )

    if args.ue_adl is not None:
        train_ids, test_ids = _ids(args.train), _ids(args.test)
        if set(train_ids) & set(test_ids):
            raise ValueError(
                f"participants both trained and tested on: {set(train_ids) & set(test_ids)}"
            )
        views = reports.AUGMENTED_VIEWS if args.augment else reports.AS_RECORDED
        scaled = [v for v in reports.scaled_views(args.scales) if v not in views]
        views = (*views, *scaled, *reports.turned_views(args.turns))
        views = (*views, *reports.retimed_views(views, args.tempos))
        train_sources = reports.ue_adl_sources(args.ue_adl, train_ids, views)
        test_sources = reports.ue_adl_sources(args.ue_adl, test_ids)
        info = {
            "data": "ue_adl",
            "root": str(args.ue_adl),
            "train_participants": train_ids,
            "test_participants": test_ids,
            "augmented_training_trials": args.augment,
            "training_tempos": list(args.tempos),
            "training_turns_deg": list(args.turns),
            "training_scales": list(args.scales),
        }
    else:
        sources = reports.procedural_sources(range(1000, 1000 + args.sim_episodes), EPISODE_S)
        cut = max(1, round(0.8 * len(sources)))
        train_sources, test_sources = sources[:cut], sources[cut:]
        info = {
            "data": "procedural",
            "train_episodes": len(train_sources),
            "test_episodes": len(test_sources),
        }
    if not test_sources:
        raise ValueError("nothing to test on")
    train_tables = tables(train_sources, "train recordings")
    test_tables = tables(test_sources, "test recordings")
    model, report = reports.evaluate(
        train_tables,
        test_tables,
        features,
        labelling,
        config,
        test_sources[0],
        sweep=not args.no_sweep,
        info=info,
    )
    model.save(args.out / "model.npz")
    paths = reports.write_report(report, args.out)
    for participant, scores in report["participants"].items():
        print(
            f"{participant}: {scores['trials']} trials, correct from the first 40 % "
            f"{100 * scores['accuracy_at_40pct']:.1f} %, 50 % "
            f"{100 * scores['accuracy_at_50pct']:.1f} %"
        )
    print("written:", ", ".join(str(p) for p in paths))
    return 0


def cmd_default_model(args: argparse.Namespace) -> int:
    if args.if_missing and args.out.exists():
        from services.predictor.model import ModelError, RegionModel

        try:
            kept = RegionModel.load(args.out, expected=service_features())
            print(f"{args.out} exists and suits the predictor's settings")
            made_from = (
                kept.info.get("episodes") if kept.info.get("command") == "default-model" else None
            )
            if made_from not in (None, args.episodes):
                print(f"(made from {made_from} episodes, where {args.episodes} are asked for: "
                      f"{PROG} default-model --out {args.out} makes it again)")  # fmt: skip
            return 0
        except ModelError as error:
            print(f"{args.out} is not usable ({error}): making it again")
    from services.predictor.training import calibration_folds, train_model
    from tools.progress import print_progress
    from tools.reach_data import report as reports

    features, labelling = service_features(), LabelConfig(s_timer_s=args.s_timer)
    sources = reports.procedural_sources(range(args.episodes), EPISODE_S)
    tables = reports.frame_tables(
        sources,
        features,
        labelling,
        args.cache,
        args.jobs,
        lambda d, t: print_progress(d, t, "simulated episodes"),
    )
    info = {
        "data": "procedural",
        "episodes": args.episodes,
        "episode_s": EPISODE_S,
        "command": "default-model",
    }
    config = _train_config(args)
    model, report = train_model(tables, features, labelling, config, info,
                                calibration_folds(tables))  # fmt: skip
    model.save(args.out)
    print(json.dumps(report, indent=2))
    print(f"model written to {args.out}")
    return 0


def cmd_score(args: argparse.Namespace) -> int:
    from services.predictor.evaluation import trial_results
    from services.predictor.model import RegionModel
    from tools.progress import print_progress
    from tools.reach_data import report as reports

    if not args.model.is_file():
        raise FileNotFoundError(f"no model at {args.model} ({PROG} default-model makes one)")
    model = RegionModel.load(args.model)
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    tables = reports.frame_tables(
        reports.procedural_sources(seeds, EPISODE_S), model.features, model.labelling,
        args.cache, args.jobs, lambda d, t: print_progress(d, t, "simulated episodes"),
    )  # fmt: skip
    results = trial_results(model, tables)
    scores = reports.scores(results)
    print(json.dumps({"model": str(args.model), "seeds": [seeds.start, seeds.stop - 1],
                      **scores}, indent=2))  # fmt: skip
    for line in reports.score_lines(scores, results):
        print(line)
    return 0


def _ids(text: str) -> list[str]:
    return [part.strip().upper() for part in text.split(",") if part.strip()]


if __name__ == "__main__":
    raise SystemExit(main())
