"""Settings of the sensor fusion service."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from common.settings import ServiceSettings
from services.sensor_fusion.pipeline import MESSAGE_VOXEL_M
from services.sensor_fusion.tracking import MotionModel


class SensorFusionSettings(ServiceSettings):
    clock: Literal["realtime", "lockstep"] = Field(
        "realtime",
        description="realtime: the closest pair is dropped under congestion, the next one "
        "replaces it; lockstep: it waits instead, as the simulator awaits the override of "
        "every frame set (one dropped would hold the loop until its lockstep timeout).",
    )
    background_dir: Path = Field(
        Path("out/background"),
        description="Folder of the background models ({cell}/{camera}.npz): loaded at start, "
        "or captured from the first frames and saved there.",
    )
    background_frames: int = Field(
        20, ge=3, description="Frames of the empty cell a new background model is fitted on."
    )
    # Upper bounds: beyond them a person is no longer told from the background, merged into
    # one voxel with their surroundings, or too small a cluster to count.
    eps_bs_m: float = Field(
        0.03, gt=0, le=0.2, description="Background subtraction margin eps_bs (m)."
    )
    voxel_m: float = Field(0.02, gt=0, le=0.1, description="Voxel size of the merged cloud (m).")
    cluster_tolerance_m: float = Field(
        0.06, gt=0, le=0.3, description="Euclidean clustering tolerance (connected voxels) (m)."
    )
    eps_worker: int = Field(
        40,
        ge=1,
        le=400,
        description="Clusters of at least this many points are person candidates (a person in "
        "full view is thousands of 2 cm voxels).",
    )
    eps_fragment: int = Field(
        8,
        ge=1,
        description="Smaller clusters of at least this many points (a hand seen on its own, "
        "its arm hidden: about 36) count within --decoy-guard-m of the robot; at "
        "--eps-worker or above, none does.",
    )
    robot_padding_m: float = Field(
        0.04,
        ge=0,
        le=0.2,
        description="Padding of the robot's link spheres in the self-filter (m).",
    )
    decoy_guard_m: float = Field(
        0.6,
        ge=0.4,
        description="Within this distance of the robot a cluster counts for the closest pair "
        "even when the detector showed it is not a person (m): at least the S of someone "
        "standing still beside the robot at its full speed (B + C + Z_S + Z_R + v_R T_R), "
        "whom the detector may miss check after check.",
    )
    max_unseen_background: float = Field(
        0.3,
        gt=0,
        lt=1,
        description="A depth frame that no longer shows more than this share of its "
        "background (no reading, or beyond it) is a blind, covered or misreading camera: "
        "nothing is published (the simulated cameras: at most about 0.1).",
    )
    tracking_model: MotionModel = Field(
        "constant_acceleration",
        description="Motion model of the closest point's Kalman filter: constant_acceleration "
        "lags a recorded reach about half as much as constant_velocity, at twice the speed "
        "noise when the worker holds still (benchmarks/bench_tracking_lag.py).",
    )
    tracking_jerk_sigma: float = Field(
        50.0, gt=0, description="White-noise jerk of the constant-acceleration model (m/s^3)."
    )
    tracking_accel_sigma: float = Field(
        3.0, gt=0, description="White-noise acceleration of the constant-velocity model (m/s^2)."
    )
    thermal_camera: str = Field("thermal", description="Camera id of the thermal camera.")
    frame_set_tolerance_s: float = Field(
        0.02, gt=0, description="Depth frames this close in time form one frame set (s)."
    )
    message_voxel_m: float = Field(
        MESSAGE_VOXEL_M, gt=0, description="Voxel size of the cluster points published (m)."
    )
    detector: bool = Field(
        True, description="Run the person detector (asynchronously) to label clusters."
    )
    detector_weights: Path | None = Field(
        None,
        description="Weights of the DT-CNN person detector (default: the shipped ones in "
        "services/sensor_fusion/weights/dt_cnn.pt).",
    )
    detector_interval_s: float = Field(
        0.5,
        ge=0,
        description="Check at most one frame set per interval (s): verdicts last 2 s, and on a "
        "small machine the detector would otherwise compete with the safety path.",
    )

    @model_validator(mode="after")
    def _voxels_connect(self) -> SensorFusionSettings:
        # Below one voxel no two voxels connect: every cluster would be a single voxel.
        if self.cluster_tolerance_m < self.voxel_m:
            raise ValueError(
                f"cluster_tolerance_m ({self.cluster_tolerance_m}) must be at least voxel_m "
                f"({self.voxel_m})"
            )
        return self

    @field_validator("detector_weights")
    @classmethod
    def _weights_exist(cls, path: Path | None) -> Path | None:
        if path is not None and not path.is_file():
            raise ValueError(f"no weights file at {path}")
        return path
