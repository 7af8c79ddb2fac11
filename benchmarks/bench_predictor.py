"""Benchmark of the predictor's compiled random forest against sklearn, one sample per call.

Trains a forest as the predictor trains it (--trees trees, all cores for training only). On
synthetic samples shaped like F(t) by default: --features int8 values in {-1, 0, 1}, mostly
0, with each of 7 classes (labels -1..5) occupying a random quarter of its prototype voxels
(the prototypes overlap: all are drawn from the same 15 % of the voxels). With --ue-adl, on
the real thing instead: F(t) of the UE ADL trials replayed through the simulator, trained on
the --train participants' trials with the default training copies (mirrored, rescaled) and
timed on the --test participant's frames, so the forest has the size of the real model's.
Then, pinned to one core, times `CompiledForest.predict_proba` on single samples (mean and
p99 over --repeats calls) against the 0.05 ms goal, and sklearn's `predict_proba` on one
sample (mean over --sklearn-repeats calls, n_jobs=1), and checks that the probabilities of
both are identical on every test sample.

    python benchmarks/bench_predictor.py --trees 100 --features 4000 --samples 3000
    python benchmarks/bench_predictor.py --ue-adl ../shared/data/ue_adl \\
        --train ADL001,ADL002,ADL003 --test ADL004
"""

from __future__ import annotations

import one_core  # first: numpy on one thread, the repository importable

# isort: split


import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import sklearn
from sklearn.ensemble import RandomForestClassifier

from services.predictor.forest import CompiledForest
from services.predictor.training import TrainConfig, forest_classifier

GOAL_MS = 0.05
SKLEARN_QUOTED_MS = 14.0  # "sklearn's predict_proba on one sample takes ~14 ms here"
LABELS = np.arange(-1, 6)
OCCUPANCY = 0.25  # of a class's prototype voxels in one sample


def voxel_samples(
    rng: np.random.Generator, prototypes: list[np.ndarray], n: int, n_features: int
) -> tuple[np.ndarray, np.ndarray]:
    """Samples whose class decides which prototype voxels are likely occupied."""
    y = rng.integers(0, len(prototypes), n)
    # Background: 85 % unknown, 12 % seen free, 3 % spuriously occupied.
    X = rng.choice(np.array([0, -1, 1], dtype=np.int8), (n, n_features), p=[0.85, 0.12, 0.03])
    for i, label in enumerate(y):
        proto = prototypes[label]
        X[i, proto[rng.random(proto.size) < OCCUPANCY]] = 1
    return X, LABELS[y]


def make_data(
    seed: int, n_train: int, n_test: int, n_features: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    size = max(n_features // 25, 4)
    pool = rng.choice(n_features, max(n_features * 3 // 20, size), replace=False)
    prototypes = [rng.choice(pool, size, replace=False) for _ in LABELS]
    X, y = voxel_samples(rng, prototypes, n_train, n_features)
    X_test, y_test = voxel_samples(rng, prototypes, n_test, n_features)
    return X, y, X_test, y_test


def per_call_ms(fn: Callable[[np.ndarray], object], samples: np.ndarray) -> np.ndarray:
    return one_core.per_call_s(fn, [(x,) for x in samples]) * 1e3


def block_mean_ms(fn: Callable[[np.ndarray], object], samples: np.ndarray) -> float:
    return one_core.block_mean_s(fn, [(x,) for x in samples]) * 1e3


def ue_adl_data(args: argparse.Namespace) -> tuple[np.ndarray, ...]:
    """F(t) and labels of the training participants' copies and the test participant's trials."""
    from services.predictor.dataset import build_dataset
    from services.predictor.features import FeatureConfig
    from services.predictor.labelling import LabelConfig
    from tools.progress import print_progress
    from tools.reach_data import report as reports

    features, labelling = FeatureConfig(), LabelConfig()

    def dataset(participants: list[str], views: Sequence, label: str):
        sources = reports.ue_adl_sources(args.ue_adl, participants, views)
        tables = reports.frame_tables(
            sources,
            features,
            labelling,
            args.cache,
            os.cpu_count(),
            lambda done, total: print_progress(done, total, label),
        )
        return build_dataset(tables, features)

    train = dataset(args.train, reports.AUGMENTED_VIEWS, "train recordings")
    test = dataset(args.test, reports.AS_RECORDED, "test recordings")
    print(
        f"UE ADL: training frames of {','.join(args.train)} (each trial in "
        f"{len(reports.AUGMENTED_VIEWS)} copies), test frames of {','.join(args.test)}"
    )
    return train.features, train.labels, test.features, test.labels


def train(args: argparse.Namespace) -> tuple[RandomForestClassifier, np.ndarray, np.ndarray]:
    if args.ue_adl is None:
        X, y, X_test, y_test = make_data(args.seed, args.samples, args.test_samples, args.features)
    else:
        X, y, X_test, y_test = ue_adl_data(args)
    t0 = time.perf_counter()
    model = forest_classifier(TrainConfig(trees=args.trees, seed=args.seed, jobs=-1))
    model.fit(X, y)
    depths = [e.tree_.max_depth for e in model.estimators_]
    print(
        f"trained {args.trees} trees on {len(X)} x {X.shape[1]} int8 samples, "
        f"{len(model.classes_)} classes, in {time.perf_counter() - t0:.1f} s (all cores); "
        f"leaves of at least {model.min_samples_leaf}; depth mean {np.mean(depths):.1f} max "
        f"{max(depths)}; accuracy on {len(X_test)} test samples {model.score(X_test, y_test):.3f}"
    )
    model.set_params(n_jobs=1)  # one sample per call: joblib threads would only add overhead
    return model, X_test, y_test


def compile_forest(model: RandomForestClassifier) -> CompiledForest:
    t0 = time.perf_counter()
    forest = CompiledForest.from_sklearn(model)
    t1 = time.perf_counter()
    forest.warm_up()
    t2 = time.perf_counter()
    print(
        f"compiled: {forest.n_nodes} nodes, {forest.to_arrays()['value'].nbytes / 1e6:.1f} MB "
        f"of class rows; from_sklearn {(t1 - t0) * 1e3:.0f} ms, warm_up {(t2 - t1) * 1e3:.1f} ms"
    )
    return forest


def check_match(model: RandomForestClassifier, forest: CompiledForest, X_test: np.ndarray) -> bool:
    expected = model.predict_proba(X_test)
    single = np.array([forest.predict_proba(x) for x in X_test])
    batch = forest.predict_proba_batch(X_test)
    exact = np.array_equal(single, expected) and np.array_equal(batch, expected)
    worst = max(np.abs(single - expected).max(), np.abs(batch - expected).max())
    print(
        f"probabilities on all {len(X_test)} test samples (single and batch) identical to "
        f"sklearn: {'yes' if exact else 'NO'} (max |difference| {worst:.1e})"
    )
    return exact


def bench_compiled(forest: CompiledForest, samples: np.ndarray) -> tuple[float, float]:
    block = block_mean_ms(forest.predict_proba, samples)
    calls = per_call_ms(forest.predict_proba, samples)
    p99 = float(np.percentile(calls, 99))
    print(f"CompiledForest.predict_proba: {len(samples)} single-sample calls")
    print(
        f"  mean {block * 1e3:.2f} us (loop-timed), per call: mean {calls.mean() * 1e3:.2f} us, "
        f"p99 {p99 * 1e3:.2f} us, max {calls.max() * 1e3:.1f} us"
    )
    passed = max(block, p99) <= GOAL_MS
    print(
        f"  goal {GOAL_MS} ms per sample: mean is {block / GOAL_MS:.2f} and p99 "
        f"{p99 / GOAL_MS:.2f} of the budget ({'PASS' if passed else 'FAIL'})"
    )
    return block, p99


def bench_sklearn(model: RandomForestClassifier, samples: np.ndarray, ours_ms: float) -> None:
    def one(x: np.ndarray) -> object:
        return model.predict_proba(x[None, :])

    one(samples[0])  # warm-up
    mean = block_mean_ms(one, samples)
    print(
        f"sklearn {sklearn.__version__} predict_proba on one sample (n_jobs=1): mean {mean:.2f} "
        f"ms over {len(samples)} calls (quoted: about {SKLEARN_QUOTED_MS:.0f} ms)"
    )
    print(f"  CompiledForest is {mean / ours_ms:.0f}x faster in this run")


def bench_batch(forest: CompiledForest, X_test: np.ndarray) -> None:
    t0 = time.perf_counter()
    forest.predict_proba_batch(X_test)
    elapsed = time.perf_counter() - t0
    print(
        f"CompiledForest.predict_proba_batch: {len(X_test)} samples in {elapsed * 1e3:.2f} ms "
        f"= {elapsed / len(X_test) * 1e6:.2f} us per sample"
    )


def _ids(text: str) -> list[str]:
    return [p for p in text.split(",") if p]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trees", type=int, default=100, help="trees in the forest (100)")
    parser.add_argument(
        "--features", type=int, default=4000, help="features per synthetic sample (4000)"
    )
    parser.add_argument(
        "--samples", type=int, default=3000, help="synthetic training samples (3000)"
    )
    parser.add_argument(
        "--test-samples", type=int, default=1000, help="synthetic test samples (1000)"
    )
    parser.add_argument(
        "--repeats", type=int, default=2000, help="single-sample compiled calls timed (2000)"
    )
    parser.add_argument(
        "--sklearn-repeats", type=int, default=50, help="single-sample sklearn calls timed (50)"
    )
    parser.add_argument("--seed", type=int, default=1, help="seed of the data and the forest")
    parser.add_argument(
        "--ue-adl",
        type=Path,
        default=None,
        help="a folder laid out like the UE ADL database: train and time on its real frames",
    )
    parser.add_argument(
        "--train",
        type=_ids,
        default="ADL001,ADL002,ADL003",
        help="participants to train on with --ue-adl (ADL001,ADL002,ADL003)",
    )
    parser.add_argument(
        "--test",
        type=_ids,
        default="ADL004",
        help="participants whose frames are timed with --ue-adl (ADL004)",
    )
    parser.add_argument(
        "--cache",
        type=Path,
        default=Path("out/predictor/cache"),
        help="rendered frame tables, shared with `python -m services.predictor evaluate`",
    )
    args = parser.parse_args(argv)
    if args.ue_adl is not None and not args.ue_adl.is_dir():
        parser.error(f"--ue-adl {args.ue_adl}: no such folder")
    counts = (args.trees, args.samples, args.test_samples, args.repeats, args.sklearn_repeats)
    if min(counts) < 1 or args.features < 25:
        parser.error("counts must be at least 1 and --features at least 25")

    model, X_test, _ = train(args)  # before pinning: training may use every core
    core = one_core.pin()
    print(f"pinned to core {core}; python {sys.version.split()[0]}, numpy {np.__version__}")
    forest = compile_forest(model)
    matched = check_match(model, forest, X_test)
    samples = X_test[np.random.default_rng(args.seed).integers(0, len(X_test), args.repeats)]
    ours, _ = bench_compiled(forest, samples)
    bench_sklearn(model, samples[: args.sklearn_repeats], ours)
    bench_batch(forest, X_test)
    return 0 if matched else 1


if __name__ == "__main__":
    raise SystemExit(main())
