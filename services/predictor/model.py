"""The region model file: a compiled forest with the feature configuration it was trained on.

One `.npz` file: the forest's flat arrays and a JSON header with the format version, the
feature and label configurations, the class labels and how the model was made. It also keeps
where each of its labels is in the cell (the recordings' region volumes). A model whose
feature configuration differs from the one the predictor runs with cannot be loaded (its
voxels would mean other places): `ModelMismatchError` says which settings differ.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from services.predictor import files
from services.predictor.features import FeatureConfig
from services.predictor.forest import CompiledForest
from services.predictor.labelling import LabelConfig
from services.predictor.recording import RegionVolumes, regions_from_json, regions_to_json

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
    # Where each label is in the cell, from the recordings it learnt from (empty: a model made
    # before they were kept, whose labels are the default cell's boxes).
    regions: RegionVolumes = field(default_factory=dict)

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
        index = self._no_region_index
        if index is None or probabilities.ndim != 1:
            return weigh_no_region(probabilities, self.forest.classes, self.no_region_weight)
        scaled = probabilities.copy()  # one frame online: the short way, the same numbers
        scaled[index] *= self.no_region_weight
        scaled /= scaled.sum()
        return scaled

    @functools.cached_property
    def _no_region_index(self) -> int | None:
        """Where P(-1) is, when it is weighted at all."""
        classes = self.forest.classes.tolist()
        if self.no_region_weight == 1.0 or -1 not in classes:
            return None
        return classes.index(-1)

    def save(self, path: str | Path) -> Path:
        header = {
            "features": self.features.to_dict(),
            "no_region_weight": self.no_region_weight,
            "labelling": {
                "s_timer_s": self.labelling.s_timer_s,
                "max_reach_s": self.labelling.max_reach_s,
                "towards_shared_area": list(self.labelling.towards_shared_area),
            },
            "info": self.info,
            "regions": regions_to_json(self.regions),
        }
        arrays = {f"forest_{k}": v for k, v in self.forest.to_arrays().items()}
        return files.write(path, FORMAT, FORMAT_VERSION, header, arrays)

    @classmethod
    def load(cls, path: str | Path, expected: FeatureConfig | None = None) -> RegionModel:
        """The model at `path`; with `expected`, refuse one trained on other features."""
        header, data = files.read(path, FORMAT, FORMAT_VERSION, ModelError, "region model")
        arrays = {k[len("forest_") :]: v for k, v in data.items() if k.startswith("forest_")}
        try:
            features = FeatureConfig.from_dict(header["features"])
            if expected is not None and features != expected:
                raise ModelMismatchError(f"{path}: {describe_mismatch(features, expected)}")
            return cls(
                CompiledForest.from_arrays(arrays),
                features,
                _label_config(header.get("labelling", {})),
                float(header.get("no_region_weight", 1.0)),
                header.get("info", {}),
                regions_from_json(header.get("regions", {})),
            )
        except ModelError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{path}: cannot read a region model: {exc}") from exc


def _label_config(values: dict) -> LabelConfig:
    return LabelConfig(
        s_timer_s=values.get("s_timer_s", LabelConfig.s_timer_s),
        max_reach_s=values.get("max_reach_s", LabelConfig.max_reach_s),
        towards_shared_area=tuple(
            values.get("towards_shared_area", LabelConfig.towards_shared_area)
        ),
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
