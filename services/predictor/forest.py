"""A trained random forest compiled into flat arrays, for single-sample inference in microseconds.

Consumes a fitted scikit-learn `RandomForestClassifier` (single output, integer class labels,
as trained offline on the int8 voxel features) and produces a `CompiledForest`: every tree's
nodes concatenated into flat arrays (split feature, threshold, absolute child indices, the leaf
class rows) plus the forest's `classes_`. `CompiledForest.predict_proba` gives the class
probabilities of one sample, `predict_proba_batch` of a batch, both equal to sklearn's
`predict_proba` (same float32 cast of the input, same leaf rows, same order of summation).
`to_arrays` / `from_arrays` let another module store the forest in an `.npz` file without
pickling sklearn objects.

Why: the predictor classifies ONE sample per camera frame. sklearn's `predict_proba` on one
sample pays input validation, joblib dispatch and per-tree Python calls (milliseconds for 100
trees: about 14 ms quoted, 4-6 ms on one core in benchmarks/bench_predictor.py), against a
budget of 0.05 ms; walking the flat arrays in one numba function costs 10-25 us. A walk is a
chain of dependent loads and unpredictable branches, so the kernel walks eight trees in lock
step without branching (a leaf points to itself; the next node is picked by index, not by a
jump), which lets the eight trees' memory loads overlap: on the real model's forest (0.6-2 M
nodes, far beyond the caches) that takes 40-50 % off the time per sample. The kernels
are compiled eagerly for the signatures they are called with (`cache=True`, so after the first
run it is a load from numba's cache), which makes the JIT happen at import rather than on the
first frame; `warm_up` additionally runs each of them once.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
from numba import types
from numba.np.numpy_support import from_dtype
from numpy.typing import NDArray

if TYPE_CHECKING:
    from sklearn.ensemble import RandomForestClassifier

logger = logging.getLogger(__name__)

LEAF = -1  # sklearn's TREE_LEAF: children_left == children_right == -1 at a leaf
LOCKSTEP_TREES = 8  # walked together; 4-16 are within a few per cent of each other
_ARRAY_KEYS = ("feature", "threshold", "left", "right", "value", "roots", "classes", "n_features")
_MAX_INDEX = np.iinfo(np.int32).max

# Read-only signatures: writable arguments convert to them safely, so every caller (including
# read-only buffers decoded from a message) hits the eagerly compiled code, never a new compile.
_I32 = types.Array(types.int32, 1, "C", readonly=True)
_I32_2D = types.Array(types.int32, 2, "C", readonly=True)
_F32_2D = types.Array(types.float32, 2, "C", readonly=True)
_F64_2D = types.Array(types.float64, 2, "C", readonly=True)
_TREE_ARGS = (_I32_2D, _F32_2D, _F64_2D, _I32)
# int8 is the feature dtype; float32 is what any other input is cast to (as sklearn does).
_INPUT_DTYPES = (np.dtype(np.int8), np.dtype(np.float32))
_SINGLE_SIGS = [
    types.float64[::1](types.Array(from_dtype(d), 1, "C", readonly=True), *_TREE_ARGS)
    for d in _INPUT_DTYPES
]
_BATCH_SIGS = [
    types.float64[:, ::1](types.Array(from_dtype(d), 2, "C", readonly=True), *_TREE_ARGS)
    for d in _INPUT_DTYPES
]


@numba.njit(cache=True, nogil=True)
def _accumulate(x, walk, split, value, roots, out):  # pragma: no cover - compiled
    """out = mean of the trees' leaf rows, added tree by tree then divided, as sklearn does.

    walk[n] = (feature, -, left, right) with leaves pointing to themselves, split[n, 1] the
    threshold as float32 (see `_walk_table`); x[f] is compared as float32, as sklearn casts X."""
    node = np.empty(LOCKSTEP_TREES, np.int64)
    for first in range(0, roots.size, LOCKSTEP_TREES):
        group = min(LOCKSTEP_TREES, roots.size - first)
        for i in range(group):
            node[i] = roots[first + i]
        moved = True
        while moved:
            moved = False
            for i in range(group):
                here = node[i]
                right = np.float32(x[walk[here, 0]]) > split[here, 1]
                there = walk[here, 2 + np.int64(right)]
                moved |= there != here
                node[i] = there
        for i in range(group):
            for k in range(out.size):
                out[k] += value[node[i], k]
    for k in range(out.size):
        out[k] /= roots.size


@numba.njit(_SINGLE_SIGS, cache=True, nogil=True)
def _proba_one(x, walk, split, value, roots):  # pragma: no cover
    out = np.zeros(value.shape[1])
    _accumulate(x, walk, split, value, roots, out)
    return out


@numba.njit(_BATCH_SIGS, cache=True, nogil=True)
def _proba_many(x, walk, split, value, roots):  # pragma: no cover
    out = np.zeros((x.shape[0], value.shape[1]))
    for i in range(x.shape[0]):
        _accumulate(x[i], walk, split, value, roots, out[i])
    return out


@dataclass(frozen=True, eq=False)
class CompiledForest:
    """All trees of a forest as flat arrays, validated on construction (and read-only copies
    when built by `from_arrays` or `from_sklearn`).

    feature, threshold, left, right: per node (n_nodes,); left/right are absolute node indices,
        both LEAF (-1) at a leaf. feature/threshold of a leaf are unused.
    value: (n_nodes, n_classes) per-node class rows as sklearn stores them; only leaf rows are
        read. roots: (n_trees,) index of each tree's root, increasing, roots[0] == 0.
    classes: (n_classes,) sklearn's `classes_`; n_features: length of one sample.
    """

    feature: NDArray[np.int32]
    threshold: NDArray[np.float64]
    left: NDArray[np.int32]
    right: NDArray[np.int32]
    value: NDArray[np.float64]
    roots: NDArray[np.int32]
    classes: NDArray[np.int64]
    n_features: int
    _walk: NDArray[np.int32] = field(init=False, repr=False)  # the kernel's node rows
    _split: NDArray[np.float32] = field(init=False, repr=False)  # the same rows, as float32

    def __post_init__(self) -> None:
        _validate(self)
        walk = _walk_table(self)
        object.__setattr__(self, "_walk", walk)
        object.__setattr__(self, "_split", walk.view(np.float32))  # made once, not per frame

    @property
    def n_trees(self) -> int:
        return int(self.roots.size)

    @property
    def n_nodes(self) -> int:
        return int(self.feature.size)

    @property
    def n_classes(self) -> int:
        return int(self.classes.size)

    @classmethod
    def from_sklearn(cls, model: RandomForestClassifier) -> CompiledForest:
        """Compile a fitted single-output forest with integer class labels."""
        estimators = getattr(model, "estimators_", None)
        if not estimators:
            raise ValueError("the forest is not fitted (it has no estimators_)")
        if getattr(model, "n_outputs_", 1) != 1:
            raise ValueError(f"only single-output forests are supported, not {model.n_outputs_}")
        classes = np.asarray(model.classes_)
        if classes.dtype.kind not in "iu":
            raise ValueError(f"class labels must be integers, not {classes.dtype}")
        parts = [_tree_arrays(e.tree_, classes.size) for e in estimators]
        sizes = np.array([p[0].size for p in parts], dtype=np.int64)
        offsets = np.concatenate(([0], np.cumsum(sizes)[:-1]))
        arrays = {
            key: np.concatenate([p[i] for p in parts])
            for i, key in enumerate(("feature", "threshold", "left", "right", "value"))
        }
        for key in ("left", "right"):
            # Tree-local child indices become absolute; leaves keep LEAF.
            local = arrays[key]
            shift = np.repeat(offsets, sizes)
            arrays[key] = np.where(local == LEAF, LEAF, local + shift)
        arrays.update(roots=offsets, classes=classes, n_features=model.n_features_in_)
        forest = cls.from_arrays(arrays)
        logger.info(
            "compiled forest: %d trees, %d nodes, %d classes, %d features",
            forest.n_trees,
            forest.n_nodes,
            forest.n_classes,
            forest.n_features,
        )
        return forest

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any]) -> CompiledForest:
        """The forest from `to_arrays` output (e.g. an `np.load`ed .npz); ValueError if invalid."""
        missing = [k for k in _ARRAY_KEYS if k not in arrays]
        if missing:
            raise ValueError(f"forest arrays are missing {missing}")
        n_features = np.asarray(arrays["n_features"])
        if n_features.shape != () or n_features.dtype.kind not in "iu":
            raise ValueError(f"n_features must be an integer scalar, not {n_features!r}")
        return cls(
            feature=_index_array(arrays["feature"], "feature"),
            threshold=_float_array(arrays["threshold"], "threshold"),
            left=_index_array(arrays["left"], "left"),
            right=_index_array(arrays["right"], "right"),
            value=_float_array(arrays["value"], "value"),
            roots=_index_array(arrays["roots"], "roots"),
            classes=_integer_array(arrays["classes"], "classes", np.int64),
            n_features=int(n_features),
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (copies) for `np.savez`; `from_arrays` restores the forest."""
        arrays = {k: np.array(getattr(self, k)) for k in _ARRAY_KEYS[:-1]}
        arrays["n_features"] = np.array(self.n_features, dtype=np.int64)
        return arrays

    def predict_proba(self, x: NDArray[Any]) -> NDArray[np.float64]:
        """Class probabilities (n_classes,) of one sample x of shape (n_features,)."""
        x = self._as_input(x, 1)
        return _proba_one(x, *self._tree_args())

    def predict_proba_batch(self, X: NDArray[Any]) -> NDArray[np.float64]:
        """Class probabilities (n, n_classes) of the samples X of shape (n, n_features)."""
        X = self._as_input(X, 2)
        return _proba_many(X, *self._tree_args())

    def predict(self, x: NDArray[Any]) -> int:
        """The most probable class label of one sample (first on ties, as sklearn's argmax)."""
        return int(self.classes[np.argmax(self.predict_proba(x))])

    def warm_up(self) -> None:
        """Run every compiled kernel once, so nothing is left to load on the first frame."""
        for dtype in _INPUT_DTYPES:
            self.predict_proba(np.zeros(self.n_features, dtype=dtype))
            self.predict_proba_batch(np.zeros((2, self.n_features), dtype=dtype))

    def _tree_args(self) -> tuple[np.ndarray, ...]:
        return self._walk, self._split, self.value, self.roots

    def _as_input(self, x: NDArray[Any], ndim: int) -> np.ndarray:
        """x as a C-contiguous int8 or float32 array of the expected shape, or ValueError."""
        x = np.asarray(x)
        if x.ndim != ndim or x.shape[-1] != self.n_features:
            expected = "(n_features,)" if ndim == 1 else "(n_samples, n_features)"
            raise ValueError(
                f"expected an array of shape {expected} with n_features={self.n_features}, "
                f"got shape {x.shape}"
            )
        if x.dtype not in _INPUT_DTYPES:
            if x.dtype.kind not in "biuf":
                raise ValueError(f"expected a numeric array, got dtype {x.dtype}")
            x = x.astype(np.float32)  # as sklearn does before comparing with the thresholds
        if x.dtype.kind == "f" and not np.isfinite(x).all():
            raise ValueError("the sample contains NaN or infinite values")
        if not (x.flags.c_contiguous and x.flags.aligned):
            x = np.require(x, requirements=("C", "A"))
        return x


def _tree_arrays(tree: Any, n_classes: int) -> tuple[np.ndarray, ...]:
    """One sklearn tree's node arrays (tree-local child indices) and its per-node class rows."""
    if tree.n_outputs != 1 or tree.value.shape[2] < n_classes:
        raise ValueError(f"unexpected tree value shape {tree.value.shape}")
    # sklearn >= 1.4 stores the (weighted) class fractions in value and a tree's predict_proba
    # returns these rows as they are; taking them unchanged keeps the sums bit-identical.
    value = tree.value[:, 0, :n_classes]
    return tree.feature, tree.threshold, tree.children_left, tree.children_right, value


def _walk_table(f: CompiledForest) -> np.ndarray:
    """One 16-byte row per node for the kernel: feature, threshold (float32 bits), left, right.

    A leaf's children are the leaf itself (feature 0), so a walk stays put once there. The
    threshold is the largest float32 not above sklearn's float64 one: for a float32 value v,
    v <= t64 exactly when v <= that float32, so every comparison comes out as sklearn's."""
    with np.errstate(over="ignore"):
        threshold = f.threshold.astype(np.float32)
    above = threshold.astype(np.float64) > f.threshold
    threshold[above] = np.nextafter(threshold[above], np.float32(-np.inf))
    walk = np.empty((f.n_nodes, 4), dtype=np.int32)
    walk[:, 0], walk[:, 1], walk[:, 2], walk[:, 3] = (
        f.feature,
        threshold.view(np.int32),
        f.left,
        f.right,
    )
    leaves = np.flatnonzero(f.left == LEAF)
    walk[leaves, 0], walk[leaves, 2], walk[leaves, 3] = 0, leaves, leaves
    return _readonly(walk)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _integer_array(a: Any, name: str, dtype: type[np.integer]) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integers, not {a.dtype}")
    info = np.iinfo(dtype)
    if a.size and (a.min() < info.min or a.max() > info.max):
        raise ValueError(f"{name} has values outside the {np.dtype(dtype)} range")
    return _readonly(np.array(a, dtype=dtype))  # a copy: the caller's array may change later


def _index_array(a: Any, name: str) -> np.ndarray:
    return _integer_array(a, name, np.int32)


def _float_array(a: Any, name: str) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be numeric, not {a.dtype}")
    return _readonly(np.array(a, dtype=np.float64))


def _validate(f: CompiledForest) -> None:
    """ValueError unless the kernels can walk every tree without leaving it or looping."""
    _check_dtypes(f)
    n_nodes = f.feature.size
    if f.feature.ndim != 1 or n_nodes == 0:
        raise ValueError(f"feature must be a non-empty 1-D array, got shape {f.feature.shape}")
    for name in ("threshold", "left", "right"):
        if getattr(f, name).shape != (n_nodes,):
            raise ValueError(f"{name} has shape {getattr(f, name).shape}, expected ({n_nodes},)")
    if f.classes.ndim != 1 or f.classes.size == 0 or np.unique(f.classes).size != f.classes.size:
        raise ValueError("classes must be a non-empty 1-D array of distinct labels")
    if f.value.shape != (n_nodes, f.classes.size):
        raise ValueError(f"value has shape {f.value.shape}, expected ({n_nodes}, n_classes)")
    if not np.isfinite(f.value).all():
        raise ValueError("value holds NaN or infinite class rows")
    if f.n_features < 1:
        raise ValueError(f"n_features must be positive, got {f.n_features}")
    _check_roots(f.roots, n_nodes)
    _check_nodes(f)


def _check_dtypes(f: CompiledForest) -> None:
    expected = {"feature": np.int32, "threshold": np.float64, "left": np.int32}
    expected |= {"right": np.int32, "value": np.float64, "roots": np.int32, "classes": np.int64}
    for name, dtype in expected.items():
        a = getattr(f, name)
        if not isinstance(a, np.ndarray) or a.dtype != dtype or not a.flags.c_contiguous:
            raise ValueError(f"{name} must be a C-contiguous {np.dtype(dtype)} array")


def _check_roots(roots: np.ndarray, n_nodes: int) -> None:
    if roots.ndim != 1 or roots.size == 0 or roots[0] != 0:
        raise ValueError("roots must be a non-empty 1-D array starting at 0")
    if np.any(np.diff(roots) <= 0) or roots[-1] >= n_nodes:
        raise ValueError("roots must increase strictly and stay below n_nodes")


def _check_nodes(f: CompiledForest) -> None:
    """Children inside their own tree and after their parent (so every walk ends at a leaf)."""
    is_leaf = f.left == LEAF
    if np.any(is_leaf != (f.right == LEAF)):
        raise ValueError("a node has exactly one child: left and right must both be LEAF or not")
    inner = np.flatnonzero(~is_leaf)
    if np.any((f.feature[inner] < 0) | (f.feature[inner] >= f.n_features)):
        raise ValueError(f"a split feature is outside [0, {f.n_features})")
    if not np.isfinite(f.threshold[inner]).all():
        raise ValueError("a split threshold is NaN or infinite")
    tree_end = np.append(f.roots[1:], f.feature.size)[np.searchsorted(f.roots, inner, "right") - 1]
    for name in ("left", "right"):
        child = getattr(f, name)[inner]
        if np.any((child <= inner) | (child >= tree_end)):
            raise ValueError(f"a {name} child index is outside its tree or not after its parent")
