"""Settings of the predictor service."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator

from common.settings import CommaVector3, ServiceSettings
from services.predictor.features import FeatureConfig

DEFAULT_MODEL = Path("out/predictor/region_model.npz")
_F = FeatureConfig()  # one set of defaults: the feature configuration's own


class PredictorSettings(ServiceSettings):
    model: Path = Field(
        DEFAULT_MODEL,
        description="Region model file (python -m services.predictor default-model makes one "
        "for the simulated cell). Without a usable model the service says so in its status "
        "and publishes no predictions.",
    )
    roi_min_m: CommaVector3 = Field(
        _F.roi_min_m,
        description="Lower corner x,y,z of the region of interest (m, cell frame).",
    )
    roi_size_m: float = Field(
        _F.roi_size_m, gt=0, description="Edge of the cubic region of interest (m)."
    )
    voxel_m: float = Field(_F.voxel_m, gt=0, description="Voxel edge (m).")
    k0: int = Field(_F.k0, ge=0, description="Number of deltas is k0 + 1.")
    kappa0: int = Field(_F.kappa0, ge=1, description="Frames between the deltas.")
    kappa1: int = Field(_F.kappa1, ge=1, description="Frames each delta spans.")
    frame_period_s: float = Field(
        _F.frame_period_s, gt=0, description="Nominal period of the cluster stream (s)."
    )
    max_gap_periods: float = Field(
        _F.max_gap_periods,
        gt=1,
        description="A longer gap between frames starts a new feature history.",
    )
    set_threshold: float = Field(
        0.3,
        gt=0,
        le=1,
        description="Regions at least this probable (and the most probable) form the predicted "
        "set; the one closest to the robot is published as region_closest_to_robot.",
    )
    robot_state_timeout_s: float = Field(
        0.1,
        gt=0,
        le=0.5,
        description="An older robot state is not used to rank regions (s): the robot moves "
        "up to 0.1 m in 0.1 s, and the region ranked nearest to where it was may not be the "
        "nearest to where it is.",
    )

    @model_validator(mode="after")
    def _features_make_sense(self) -> PredictorSettings:
        self.feature_config()  # raises ValueError (exit 2) for an ROI of partial voxels etc.
        return self

    def feature_config(self) -> FeatureConfig:
        return FeatureConfig(
            roi_min_m=self.roi_min_m,
            roi_size_m=self.roi_size_m,
            voxel_m=self.voxel_m,
            k0=self.k0,
            kappa0=self.kappa0,
            kappa1=self.kappa1,
            frame_period_s=self.frame_period_s,
            max_gap_periods=self.max_gap_periods,
        )
