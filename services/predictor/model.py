"""The region model file: a compiled forest with the feature configuration it was trained on.

One `.npz` file: the forest's flat arrays and a JSON header with the format version, the
feature and label configurations, the class labels and how the model was made. A model whose
feature configuration differs from the one the predictor runs with cannot be loaded (its
voxels would mean other places): `ModelMismatchError` says which settings differ.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from services.predictor.features import FeatureConfig
from services.predictor.forest import CompiledForest
from services.predictor.labelling import LabelConfig

FORMAT = "hrc-region-model"
FORMAT_VERSION = 1


class ModelError(ValueError):
    """A file that is not a region model this version can read."""


class ModelMismatchError(ModelError):
    """A model trained with another feature configuration than the running one."""


@dataclass(frozen=True)
class RegionModel:
    forest: CompiledForest
    features: FeatureConfig
    labelling: LabelConfig = field(default_factory=LabelConfig)
    # The forest learns "no region" from far more frames (rest, other motions, the way back)
    # than any region, so on a new person it leans to -1; this factor on P(-1), chosen on
    # held-out trials at training, sets the operating point (1: the forest's own).
    no_region_weight: float = 1.0
    info: dict = field(default_factory=dict)  # how it was made: data, trees, scores

    def __post_init__(self) -> None:
        if self.forest.n_features != self.features.n_features:
            raise ModelError(
                f"the forest takes {self.forest.n_features} features, the feature "
                f"configuration makes {self.features.n_features}"
            )
        if not 0.0 < self.no_region_weight <= 1.0:
            raise ModelError(f"no_region_weight {self.no_region_weight} outside (0, 1]")

    @property
    def labels(self) -> tuple[int, ...]:
        return tuple(int(c) for c in self.forest.classes)

    def probabilities(self, feature_vector: NDArray) -> NDArray[np.float64]:
        """Per-label probabilities of one F(t), with "no region" weighted."""
        return self.weighted(self.forest.predict_proba(feature_vector))

    def probabilities_batch(self, features: NDArray) -> NDArray[np.float64]:
        return self.weighted(self.forest.predict_proba_batch(features))

    def weighted(self, probabilities: NDArray[np.float64]) -> NDArray[np.float64]:
        return weigh_no_region(probabilities, self.forest.classes, self.no_region_weight)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        header = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "features": self.features.to_dict(),
            "no_region_weight": self.no_region_weight,
            "labelling": {
                "s_timer_s": self.labelling.s_timer_s,
                "max_reach_s": self.labelling.max_reach_s,
                "towards_shared_area": list(self.labelling.towards_shared_area),
            },
            "info": self.info,
        }
        arrays = {f"forest_{k}": v for k, v in self.forest.to_arrays().items()}
        with path.open("wb") as out:
            np.savez_compressed(out, header=np.array(json.dumps(header)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path, expected: FeatureConfig | None = None) -> RegionModel:
        """The model at `path`; with `expected`, refuse one trained on other features."""
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["header"]))
                arrays = {
                    k[len("forest_") :]: data[k] for k in data.files if k.startswith("forest_")
                }
        except (OSError, KeyError, ValueError) as exc:
            raise ModelError(f"{path}: cannot read a region model: {exc}") from exc
        if header.get("format") != FORMAT or header.get("version") != FORMAT_VERSION:
            raise ModelError(
                f"{path}: not a version {FORMAT_VERSION} region model "
                f"(format {header.get('format')!r}, version {header.get('version')!r})"
            )
        features = FeatureConfig.from_dict(header["features"])
        if expected is not None and features != expected:
            raise ModelMismatchError(f"{path}: {describe_mismatch(features, expected)}")
        labelling = header.get("labelling", {})
        return cls(
            forest=CompiledForest.from_arrays(arrays),
            features=features,
            labelling=LabelConfig(
                s_timer_s=labelling.get("s_timer_s", LabelConfig.s_timer_s),
                max_reach_s=labelling.get("max_reach_s", LabelConfig.max_reach_s),
                towards_shared_area=tuple(
                    labelling.get("towards_shared_area", LabelConfig.towards_shared_area)
                ),
            ),
            no_region_weight=float(header.get("no_region_weight", 1.0)),
            info=header.get("info", {}),
        )


def weigh_no_region(probabilities: NDArray, classes: NDArray, weight: float) -> NDArray:
    """Probabilities (..., n_classes) with P(-1) scaled by `weight`, renormalised."""
    if weight == 1.0 or -1 not in classes:
        return probabilities
    scaled = np.array(probabilities, dtype=np.float64)
    scaled[..., int(np.flatnonzero(classes == -1)[0])] *= weight
    return scaled / scaled.sum(axis=-1, keepdims=True)


def describe_mismatch(trained: FeatureConfig, running: FeatureConfig) -> str:
    a, b = trained.to_dict(), running.to_dict()
    diffs = [f"{k}: model {a[k]} != running {b[k]}" for k in a if a[k] != b[k]]
    return "trained with other features (" + "; ".join(diffs) + ")"
