"""One pydantic model per key expression: the message schemas of the whole system.

Every message is frozen, forbids extra fields and carries `schema_version`, `cell`, `seq`,
`stamp_ns` (when it was made) and `source_stamp_ns` (the capture stamp of the oldest sensor
frame it depends on, so latency can be measured at every hop). Arrays are numpy arrays
declared with an `ArraySpec`; the codec sends them as raw bytes, never as JSON. Units are SI
except depth, which is in millimetres as the sensors give it.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from common.codec import ArraySpec

# A workcell camera further than this from the cell origin is a pose in the wrong unit.
MAX_CAMERA_DISTANCE_M = 20.0
# No link of an industrial arm is bounded by a larger sphere (the SIA5D's largest: 0.14 m).
MAX_LINK_SPHERE_RADIUS_M = 1.0

Vector3 = Annotated[np.ndarray, ArraySpec("f8", (3,), "m")]
Pose = Annotated[np.ndarray, ArraySpec("f8", (4, 4), "m")]
JointVector = Annotated[np.ndarray, ArraySpec("f8", (None,), "rad")]
# Nanoseconds (or a sequence number): int64, as every clock and array header holds them.
MAX_STAMP = 2**63 - 1
Stamp = Annotated[int, Field(ge=0, le=MAX_STAMP)]
Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]+$", max_length=64)]
Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class Message(BaseModel):
    """Fields every message carries."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)
    SCHEMA_VERSION: ClassVar[int] = 1

    schema_version: int = 1
    cell: Name
    seq: Stamp
    stamp_ns: Stamp
    source_stamp_ns: Stamp

    @model_validator(mode="after")
    def _known_version(self):
        if self.schema_version != self.SCHEMA_VERSION:
            raise ValueError(f"schema_version {self.schema_version} != {self.SCHEMA_VERSION}")
        return self


class DepthFrame(Message):
    """`sensors/{camera}/depth`: one depth image, millimetres, 0 where there is no reading."""

    camera: Name
    depth_mm: Annotated[np.ndarray, ArraySpec("u2", (None, None), "mm")]


class ThermalFrame(Message):
    """`sensors/{camera}/thermal`: one radiometric image in degrees Celsius."""

    camera: Name
    temperature_c: Annotated[np.ndarray, ArraySpec("f4", (None, None), "degC")]


class CameraInfo(Message):
    """`sensors/{camera}/info`: pinhole intrinsics and the camera pose in the cell frame.

    `pose_cell_from_camera` maps points of the optical frame (x right, y down, z forward) into
    the cell frame. `mounted_with` names the depth camera a thermal camera is rigidly next to.
    """

    camera: Name
    kind: Literal["depth", "thermal"]
    model: str
    width: Annotated[int, Field(gt=0, le=8192)]
    height: Annotated[int, Field(gt=0, le=8192)]
    fx: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    fy: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    cx: Finite
    cy: Finite
    pose_cell_from_camera: Pose
    min_range_m: NonNegative
    max_range_m: NonNegative
    rate_hz: Annotated[float, Field(gt=0)]
    mounted_with: Name | None = None

    @model_validator(mode="after")
    def _rigid_pose(self):
        # A pose that is no rigid motion (a scaled rotation, a translation in millimetres)
        # still segments the person, but puts their points far from where they are.
        pose = self.pose_cell_from_camera
        rotation = pose[:3, :3]
        if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-4) or (
            np.linalg.det(rotation) <= 0
        ):
            raise ValueError("pose_cell_from_camera: its rotation is not a rotation")
        if not np.allclose(pose[3], (0.0, 0.0, 0.0, 1.0)):
            raise ValueError("pose_cell_from_camera: its last row is not (0, 0, 0, 1)")
        if np.linalg.norm(pose[:3, 3]) > MAX_CAMERA_DISTANCE_M:
            raise ValueError(
                f"pose_cell_from_camera: the camera {np.linalg.norm(pose[:3, 3]):.1f} m from "
                f"the cell origin (more than {MAX_CAMERA_DISTANCE_M:.0f} m: millimetres?)"
            )
        return self


class RobotState(Message):
    """`robot/state`: joints, link spheres in the cell frame, and the speed scaling applied.

    `link_spheres` rows are (x, y, z, radius); `sphere_link` gives the link index of each row
    into `link_names`. `override_age_s` is None until a valid override has arrived.
    `override_source_stamp_ns` is the capture stamp behind the override in force, so the
    capture-to-apply latency is `stamp_ns - override_source_stamp_ns`.
    """

    q: JointVector
    q_dot: Annotated[np.ndarray, ArraySpec("f8", (None,), "rad/s")]
    tcp_pose: Pose
    link_spheres: Annotated[np.ndarray, ArraySpec("f8", (None, 4), "m")]
    sphere_link: Annotated[np.ndarray, ArraySpec("i2", (None,))]
    link_names: tuple[Name, ...]
    applied_k: Probability
    k_override: Probability
    k_watchdog: Probability
    mode: Literal["stopped", "stopping", "reduced", "full"]
    override_age_s: NonNegative | None
    override_source_stamp_ns: Stamp | None
    overrides_rejected: Annotated[int, Field(ge=0)]
    task_time_s: NonNegative
    cycle: Annotated[int, Field(ge=0)]
    clock: Literal["realtime", "lockstep"]
    # The braking model in force (stop from full speed in stop_time_s), for S(t)'s T_S; the
    # most applied_k rises per second and the control period, for how much faster and how
    # much longer than T_R the robot may go on an override.
    stop_time_s: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    rise_rate_per_s: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    control_period_s: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    watchdog_timeout_s: Annotated[float, Field(gt=0, allow_inf_nan=False)]

    @model_validator(mode="after")
    def _consistent(self):
        if self.q.shape != self.q_dot.shape:
            raise ValueError("q and q_dot differ in length")
        if self.sphere_link.shape[0] != self.link_spheres.shape[0]:
            raise ValueError("one link index per sphere")
        # Without spheres no person is ever near the robot: perception would see nobody.
        if self.link_spheres.shape[0] == 0:
            raise ValueError("no link spheres: the robot's body is unknown")
        if not (self.sphere_link.min() >= 0 and self.sphere_link.max() < len(self.link_names)):
            raise ValueError("sphere_link out of range of link_names")
        if (self.link_spheres[:, 3] < 0).any():
            raise ValueError("negative sphere radius")
        # The self-filter removes every point within a sphere: a huge one would remove the
        # whole cell, and everybody in it.
        if (self.link_spheres[:, 3] > MAX_LINK_SPHERE_RADIUS_M).any():
            raise ValueError(f"a link sphere over {MAX_LINK_SPHERE_RADIUS_M} m in radius")
        return self


class HumanClusters(Message):
    """`perception/humans`: downsampled points of every person-candidate cluster.

    Points of cluster i are those with `point_cluster == i`; `ids`, `labels` and
    `confidences` are per cluster.
    """

    points: Annotated[np.ndarray, ArraySpec("f4", (None, 3), "m")]
    temperatures_c: Annotated[np.ndarray, ArraySpec("f4", (None,), "degC", finite=False)]
    point_cluster: Annotated[np.ndarray, ArraySpec("i4", (None,))]
    ids: tuple[int, ...]
    labels: tuple[Literal["person", "not_person", "unverified"], ...]
    confidences: tuple[Probability, ...]

    @model_validator(mode="after")
    def _consistent(self):
        n = self.points.shape[0]
        if self.temperatures_c.shape[0] != n or self.point_cluster.shape[0] != n:
            raise ValueError("one temperature and one cluster index per point")
        if not len(self.ids) == len(self.labels) == len(self.confidences):
            raise ValueError("ids, labels and confidences differ in length")
        if n and not (self.point_cluster.min() >= 0 and self.point_cluster.max() < len(self.ids)):
            raise ValueError("point_cluster out of range")
        return self


class ClosestPoints(Message):
    """`perception/closest`: the closest human-robot pair, raw and Kalman-tracked."""

    present: bool
    human_point: Vector3
    robot_point: Vector3
    distance_m: NonNegative
    link_index: Annotated[int, Field(ge=-1)]
    cluster_id: int
    human_temperature_c: float | None
    tracked_point: Vector3
    tracked_velocity: Annotated[np.ndarray, ArraySpec("f8", (3,), "m/s")]
    tracked_covariance: Annotated[np.ndarray, ArraySpec("f8", (6, 6))]
    robot_point_velocity: Annotated[np.ndarray, ArraySpec("f8", (3,), "m/s")]
    # The robot state whose joint velocities gave robot_point_velocity: its applied k and
    # stamp (None without a person), for how much faster the robot may go than it went.
    robot_applied_k: Probability | None = None
    robot_state_stamp_ns: Stamp | None = None
    # Every link sphere's distance to its nearest human point beyond distance_m (m), and its
    # approach speed towards that point (m/s): another sphere may come nearer faster. Empty
    # without a person.
    sphere_gaps_m: Annotated[np.ndarray, ArraySpec("f8", (None,), "m")] = Field(
        default_factory=lambda: np.zeros(0)
    )
    sphere_approach_m_s: Annotated[np.ndarray, ArraySpec("f8", (None,), "m/s")] = Field(
        default_factory=lambda: np.zeros(0)
    )

    @model_validator(mode="after")
    def _robot_state_known(self):
        if not self.present:
            return self
        if self.robot_applied_k is None or self.robot_state_stamp_ns is None:
            raise ValueError("a closest pair needs the robot state it was measured with")
        gaps, speeds = self.sphere_gaps_m, self.sphere_approach_m_s
        if gaps.shape != speeds.shape or len(gaps) == 0:
            raise ValueError("a closest pair needs every sphere's gap and approach speed")
        if gaps.min() < -1e-6:
            raise ValueError("a sphere nearer than the closest pair")
        return self


class RegionPrediction(Message):
    """`prediction/region`: per-region probabilities (label -1 is "no region")."""

    labels: tuple[int, ...]
    probabilities: Annotated[np.ndarray, ArraySpec("f8", (None,))]
    region: int
    region_closest_to_robot: int
    # That region's volume (cell frame, m), as the model knows it: what the robot must keep
    # clear of. None with "no region" (or from a predictor that does not say).
    region_lower_m: tuple[Finite, Finite, Finite] | None = None
    region_upper_m: tuple[Finite, Finite, Finite] | None = None

    @model_validator(mode="after")
    def _consistent(self):
        if len(self.labels) != self.probabilities.shape[0]:
            raise ValueError("one probability per label")
        lower, upper = self.region_lower_m, self.region_upper_m
        if (lower is None) != (upper is None):
            raise ValueError("a region volume needs both corners")
        if lower is not None and not all(a <= b for a, b in zip(lower, upper, strict=True)):
            raise ValueError("region_lower_m must not exceed region_upper_m")
        return self


class NextPartPrediction(Message):
    """`prediction/next_part`: which part the worker will need next."""

    part: int
    probabilities: Annotated[np.ndarray, ArraySpec("f8", (None,))]


class SpeedOverride(Message):
    """`safety/override`: the speed scaling k and every term that explains it."""

    k: Probability
    separation_m: NonNegative
    warning_m: NonNegative
    distance_m: NonNegative | None
    alpha: Probability
    v_h: Finite
    # The robot's approach speed over T_R: its travel towards the human while it still acts
    # on older commands, over T_R, as k and the path may speed up (B: its travel braking).
    v_r: Finite
    t_r: NonNegative
    t_s: NonNegative
    b: NonNegative
    c: NonNegative
    z_s: NonNegative
    z_r: NonNegative
    mode: Literal["fis", "constant", "fail_safe"]
    reason: str = ""
    # The publishing instance: the bridge keeps one watchdog per source and applies the
    # minimum k of the fresh ones, so replicas of the safety FIS can run side by side.
    source: Name = "safety_fis"


class SimTruth(Message):
    """`sim/truth`: simulator ground truth, for evaluators only, never a service input."""

    step: Annotated[int, Field(ge=0)]
    worker_present: bool
    keypoints: Annotated[np.ndarray, ArraySpec("f8", (None, 3), "m")]
    keypoint_names: tuple[str, ...]
    reaching_region: int
    reaching_hand: Literal["left", "right"] | None
    reach_start_ns: Stamp | None
    reach_end_ns: Stamp | None
    min_distance_m: Finite | None
    closest_human_point: Vector3
    closest_robot_point: Vector3
    motion_source: str


class ReachStart(Message):
    """`sim/reach_start`: a reach into `region` starts now (`source_stamp_ns`), as the worker
    marks it for the semi-automatic training data; `hand` moves."""

    region: Annotated[int, Field(ge=-1)]
    hand: Literal["left", "right"] | None = None


class SimClock(Message):
    """`sim/clock`: the lockstep tick; the robot bridge advances to `sim_time_ns` on it."""

    step: Annotated[int, Field(ge=0)]
    sim_time_ns: Stamp
    # The newest override the simulator saw before this tick: the bridge takes it into
    # account before stepping, so a lockstep run does not depend on delivery order.
    override_stamp_ns: Stamp | None = None


class ServiceStatus(Message):
    """Reply of `{service}/{instance}/status`: counters, rates and latencies of one instance."""

    service: Name
    instance: Name
    state: str
    uptime_s: NonNegative
    counters: dict[str, int]
    processing_ms_p50: NonNegative | None
    processing_ms_p99: NonNegative | None
    config_digest: str
    notes: tuple[str, ...] = ()
    details: dict[str, float | int | str | None] = {}


ALL_MESSAGES: tuple[type[Message], ...] = (
    DepthFrame,
    ThermalFrame,
    CameraInfo,
    RobotState,
    HumanClusters,
    ClosestPoints,
    RegionPrediction,
    NextPartPrediction,
    ReachStart,
    SpeedOverride,
    SimTruth,
    SimClock,
    ServiceStatus,
)
