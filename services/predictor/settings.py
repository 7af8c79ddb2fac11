"""Settings of the predictor service."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from common.settings import CommaVector3, ServiceSettings
from services.predictor.features import FeatureConfig

DEFAULT_MODEL = Path("out/predictor/region_model.npz")


class PredictorSettings(ServiceSettings):
    model: Path = Field(
        DEFAULT_MODEL,
        description="Region model file (python -m services.predictor default-model makes one "
        "for the simulated cell). Without a usable model the service says so in its status "
        "and publishes no predictions.",
    )
    roi_min_m: CommaVector3 = Field(
        (0.30, -0.50, -0.05),
        description="Lower corner x,y,z of the region of interest (m, cell frame).",
    )
    roi_size_m: float = Field(1.0, gt=0, description="Edge of the cubic region of interest (m).")
    voxel_m: float = Field(0.1, gt=0, description="Voxel edge (m).")
    k0: int = Field(2, ge=0, description="Number of deltas is k0 + 1.")
    kappa0: int = Field(3, ge=1, description="Frames between the deltas.")
    kappa1: int = Field(3, ge=1, description="Frames each delta spans.")
    frame_period_s: float = Field(
        1.0 / 30.0, gt=0, description="Nominal period of the cluster stream (s)."
    )
    max_gap_periods: float = Field(
        2.5, gt=1, description="A longer gap between frames starts a new feature history."
    )
    set_threshold: float = Field(
        0.3,
        gt=0,
        le=1,
        description="Regions at least this probable (and the most probable) form the predicted "
        "set; the one closest to the robot is published as region_closest_to_robot.",
    )
    robot_state_timeout_s: float = Field(
        0.5, gt=0, description="An older robot state is not used to rank regions (s)."
    )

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
