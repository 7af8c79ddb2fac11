"""CompiledForest against scikit-learn's RandomForestClassifier on int8 {-1, 0, 1} features.

The compiled forest adds the same leaf rows in the same order and divides by the same count as
sklearn's `predict_proba`, so probabilities are compared for exact (bitwise) equality.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sklearn.ensemble import RandomForestClassifier

from services.predictor.forest import LEAF, CompiledForest

N_FEATURES = 300
LABELS_7 = (-1, 0, 1, 2, 3, 4, 5)


def voxel_data(
    seed: int, n: int, labels: tuple[int, ...], n_features: int = N_FEATURES
) -> tuple[np.ndarray, np.ndarray]:
    """Sparse int8 {-1, 0, 1} samples whose class shifts the occupancy of a feature band."""
    rng = np.random.default_rng(seed)
    y = rng.choice(np.array(labels), n)
    band = np.searchsorted(np.array(labels), y) * (n_features // len(labels))
    X = rng.choice(np.array([-1, 0, 1], dtype=np.int8), (n, n_features), p=[0.1, 0.8, 0.1])
    cols = band[:, None] + rng.integers(0, n_features // len(labels), (n, 8))
    X[np.arange(n)[:, None], cols] = 1
    return X, y


def fit(seed: int, labels: tuple[int, ...] = LABELS_7, **params: Any) -> RandomForestClassifier:
    X, y = voxel_data(seed, 600, labels)
    return RandomForestClassifier(random_state=seed, **params).fit(X, y)


@pytest.fixture(scope="module")
def trained() -> tuple[RandomForestClassifier, CompiledForest]:
    model = fit(0, n_estimators=15)
    forest = CompiledForest.from_sklearn(model)
    forest.warm_up()
    return model, forest


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize(
    ("labels", "params"),
    [
        (LABELS_7, {"n_estimators": 1}),
        (LABELS_7, {"n_estimators": 10, "max_depth": 4}),
        (LABELS_7, {"n_estimators": 20}),
        ((-1, 3), {"n_estimators": 8, "min_samples_leaf": 5}),
        ((0, 1, 2), {"n_estimators": 8, "class_weight": "balanced", "bootstrap": False}),
    ],
)
def test_matches_sklearn_on_every_sample(
    seed: int, labels: tuple[int, ...], params: dict[str, Any]
) -> None:
    model = fit(seed, labels, **params)
    forest = CompiledForest.from_sklearn(model)
    X, _ = voxel_data(seed + 100, 200, labels)
    expected = model.predict_proba(X)
    np.testing.assert_array_equal(forest.predict_proba_batch(X), expected)
    for x, row in zip(X, expected, strict=True):
        np.testing.assert_array_equal(forest.predict_proba(x), row)
    np.testing.assert_array_equal(forest.classes, model.classes_)
    assert forest.n_trees == params["n_estimators"]


def test_predict_matches_sklearn(trained: tuple[RandomForestClassifier, CompiledForest]) -> None:
    model, forest = trained
    X, _ = voxel_data(7, 100, LABELS_7)
    assert [forest.predict(x) for x in X] == model.predict(X).tolist()


def test_other_dtypes_are_cast_to_float32_like_sklearn(
    trained: tuple[RandomForestClassifier, CompiledForest],
) -> None:
    model, forest = trained
    X, _ = voxel_data(8, 100, LABELS_7)
    noisy = X + np.random.default_rng(8).normal(0.0, 0.3, X.shape)  # float64 near thresholds
    np.testing.assert_array_equal(forest.predict_proba_batch(noisy), model.predict_proba(noisy))
    for dtype in (np.int64, np.float32, np.float64, np.int16):
        np.testing.assert_array_equal(
            forest.predict_proba_batch(X.astype(dtype)), model.predict_proba(X)
        )
    np.testing.assert_array_equal(forest.predict_proba(noisy[0]), model.predict_proba(noisy)[0])
    # 0.5 + 1e-9 is above the 0.5 thresholds in float64 but rounds to 0.5 in float32.
    edge = np.where(X[:20] > 0, 0.5 + 1e-9, X[:20]).astype(np.float64)
    np.testing.assert_array_equal(forest.predict_proba_batch(edge), model.predict_proba(edge))


def test_single_and_batch_agree_for_any_memory_layout(
    trained: tuple[RandomForestClassifier, CompiledForest],
) -> None:
    _, forest = trained
    X, _ = voxel_data(9, 50, LABELS_7)
    batch = forest.predict_proba_batch(X)
    readonly = X.copy()
    readonly.setflags(write=False)  # e.g. np.frombuffer over a received message
    strided = np.asfortranarray(X)
    for i in range(len(X)):
        np.testing.assert_array_equal(forest.predict_proba(X[i]), batch[i])
        np.testing.assert_array_equal(forest.predict_proba(readonly[i]), batch[i])
        np.testing.assert_array_equal(forest.predict_proba(strided[i]), batch[i])
    np.testing.assert_array_equal(forest.predict_proba_batch(readonly), batch)
    np.testing.assert_array_equal(forest.predict_proba_batch(strided), batch)
    np.testing.assert_allclose(batch.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_empty_batch(trained: tuple[RandomForestClassifier, CompiledForest]) -> None:
    _, forest = trained
    out = forest.predict_proba_batch(np.zeros((0, N_FEATURES), dtype=np.int8))
    assert out.shape == (0, forest.n_classes)


def test_round_trip_through_arrays_and_npz(
    trained: tuple[RandomForestClassifier, CompiledForest], tmp_path: Path
) -> None:
    model, forest = trained
    X, _ = voxel_data(10, 100, LABELS_7)
    path = tmp_path / "forest.npz"
    np.savez(path, **forest.to_arrays())
    with np.load(path) as stored:
        loaded = CompiledForest.from_arrays(stored)
    again = CompiledForest.from_arrays(forest.to_arrays())
    for other in (loaded, again):
        assert other.n_features == forest.n_features
        for key, value in forest.to_arrays().items():
            np.testing.assert_array_equal(other.to_arrays()[key], value)
            assert other.to_arrays()[key].dtype == value.dtype
        np.testing.assert_array_equal(other.predict_proba_batch(X), model.predict_proba(X))


def test_arrays_are_read_only_copies(
    trained: tuple[RandomForestClassifier, CompiledForest],
) -> None:
    _, forest = trained
    arrays = forest.to_arrays()
    copy = CompiledForest.from_arrays(arrays)
    arrays["threshold"][:] = 99.0  # the caller's arrays stay theirs
    assert not np.any(copy.threshold == 99.0)
    with pytest.raises(ValueError, match="read-only"):
        copy.value[0, 0] = 1.0


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(N_FEATURES - 1, dtype=np.int8),
        np.zeros(N_FEATURES + 1, dtype=np.int8),
        np.zeros((1, N_FEATURES), dtype=np.int8),
        np.zeros((), dtype=np.int8),
        np.array(["a"] * N_FEATURES),
        np.full(N_FEATURES, np.nan),
    ],
    ids=["short", "long", "2-D", "scalar", "strings", "nan"],
)
def test_bad_single_sample_raises(
    trained: tuple[RandomForestClassifier, CompiledForest], bad: np.ndarray
) -> None:
    _, forest = trained
    with pytest.raises(ValueError, match=r"shape|numeric|NaN"):
        forest.predict_proba(bad)


@pytest.mark.parametrize(
    "bad",
    [np.zeros(N_FEATURES, dtype=np.int8), np.zeros((3, N_FEATURES - 1)), np.zeros((1, 1, 300))],
    ids=["1-D", "short rows", "3-D"],
)
def test_bad_batch_raises(
    trained: tuple[RandomForestClassifier, CompiledForest], bad: np.ndarray
) -> None:
    _, forest = trained
    with pytest.raises(ValueError, match="shape"):
        forest.predict_proba_batch(bad)


def corrupt(arrays: dict[str, np.ndarray], key: str, fn: Any) -> dict[str, np.ndarray]:
    arrays = {k: v.copy() for k, v in arrays.items()}
    arrays[key] = fn(arrays[key])
    return arrays


def first_inner(arrays: dict[str, np.ndarray]) -> int:
    return int(np.flatnonzero(arrays["left"] != LEAF)[0])


def set_at(a: np.ndarray, i: int, v: Any) -> np.ndarray:
    a[i] = v
    return a


@pytest.mark.parametrize(
    ("key", "fn", "message"),
    [
        ("left", lambda a: set_at(a, 0, a.size), "left child"),
        ("right", lambda a: set_at(a, 0, 0), "right child"),  # a cycle back to the root
        ("left", lambda a: set_at(a, 0, LEAF), "exactly one child"),
        ("feature", lambda a: set_at(a, 0, N_FEATURES), "split feature"),
        ("feature", lambda a: set_at(a, 0, -2), "split feature"),
        ("threshold", lambda a: set_at(a, 0, np.nan), "threshold"),
        ("threshold", lambda a: a[:-1], "shape"),
        ("value", lambda a: a[:, :-1], "value has shape"),
        ("value", lambda a: set_at(a, 0, np.inf), "NaN or infinite"),
        ("roots", lambda a: a + 1, "starting at 0"),
        ("roots", lambda a: a[::-1].copy(), "starting at 0|increase"),
        ("roots", lambda a: np.append(a, 10**6), "increase|below"),
        ("classes", lambda a: np.zeros_like(a), "distinct"),
        ("classes", lambda a: a.astype(str), "integers"),
        ("left", lambda a: a.astype(np.float64), "integers"),
        ("left", lambda a: a.astype(np.int64) + 2**31, "int32 range"),
        ("n_features", lambda a: np.array([N_FEATURES]), "integer scalar"),
        ("n_features", lambda a: np.array(0), "positive"),
    ],
)
def test_from_arrays_rejects_inconsistent_arrays(
    trained: tuple[RandomForestClassifier, CompiledForest], key: str, fn: Any, message: str
) -> None:
    _, forest = trained
    arrays = forest.to_arrays()
    assert first_inner(arrays) == 0  # the root of the first tree splits
    with pytest.raises(ValueError, match=message):
        CompiledForest.from_arrays(corrupt(arrays, key, fn))


def test_from_arrays_rejects_a_child_in_the_next_tree(
    trained: tuple[RandomForestClassifier, CompiledForest],
) -> None:
    _, forest = trained
    arrays = forest.to_arrays()
    arrays["right"][0] = arrays["roots"][1]  # after its parent, but the second tree's root
    with pytest.raises(ValueError, match="outside its tree"):
        CompiledForest.from_arrays(arrays)


def test_from_arrays_reports_missing_keys(
    trained: tuple[RandomForestClassifier, CompiledForest],
) -> None:
    arrays = trained[1].to_arrays()
    del arrays["roots"]
    with pytest.raises(ValueError, match="missing"):
        CompiledForest.from_arrays(arrays)


def test_from_sklearn_rejects_unfitted_and_non_integer_labels() -> None:
    with pytest.raises(ValueError, match="not fitted"):
        CompiledForest.from_sklearn(RandomForestClassifier())
    X, y = voxel_data(11, 100, (0, 1))
    model = RandomForestClassifier(n_estimators=2, random_state=0).fit(X, np.where(y, "a", "b"))
    with pytest.raises(ValueError, match="integers"):
        CompiledForest.from_sklearn(model)


def test_single_leaf_tree() -> None:
    X, _ = voxel_data(12, 50, (0, 1))
    model = RandomForestClassifier(n_estimators=3, random_state=0).fit(X, np.full(50, 4))
    forest = CompiledForest.from_sklearn(model)
    assert forest.n_nodes == 3  # every tree is just its root leaf
    np.testing.assert_array_equal(forest.predict_proba_batch(X), model.predict_proba(X))
    assert forest.predict(X[0]) == 4


def test_thresholds_between_float32_values_split_as_sklearn() -> None:
    # Continuous features: sklearn's thresholds are float64 midpoints of float32 values, most
    # not float32 themselves; the kernel's float32 thresholds must send every value the same
    # way, the float32 values nearest to each threshold included.
    rng = np.random.default_rng(5)
    X = rng.normal(size=(400, 12)).astype(np.float32)
    y = (X[:, 0] + X[:, 1] ** 2 > 0.5).astype(int) + (X[:, 2] > 0)
    model = RandomForestClassifier(n_estimators=11, random_state=0).fit(X, y)
    forest = CompiledForest.from_sklearn(model)
    inner = np.flatnonzero(forest.left != LEAF)
    nearest = forest.threshold[inner].astype(np.float32)
    assert np.any(nearest != forest.threshold[inner])
    values = np.concatenate([np.nextafter(nearest, np.float32(-np.inf)), nearest,
                             np.nextafter(nearest, np.float32(np.inf))])  # fmt: skip
    samples = np.repeat(X[:1], values.size, axis=0)
    samples[np.arange(values.size), np.tile(forest.feature[inner], 3)] = values
    for batch in (X, samples):
        expected = model.predict_proba(batch)
        np.testing.assert_array_equal(forest.predict_proba_batch(batch), expected)
        np.testing.assert_array_equal([forest.predict_proba(x) for x in batch], expected)
