"""Kinematic and collision model of a serial robot arm, shared by simulator, perception and safety.

The model is a serial chain of revolute joints.  Every link carries a small set of collision
spheres expressed in its own frame; forward kinematics places them in the cell frame.  All
evaluation is vectorised numpy so that it can run inside the 125 Hz bridge loop and the 30 Hz
perception loop; the chain itself is walked joint by joint because each frame depends on the
previous one.

Conventions follow URDF: a joint's origin (xyz, rpy) is the pose of the child link frame in the
parent link frame at q = 0, rpy are fixed-axis roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)),
and the joint rotates the child about ``axis`` expressed in the joint frame.
"""

from __future__ import annotations

import functools
import importlib.resources
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.geometry import rotation_from_rpy

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Version of the JSON layout written by ``common.urdf`` and read by :func:`read_sphere_json`.
SPHERE_FILE_FORMAT = 1
# A robot state this close to the frames is of their instant (125 Hz: usually within 4 ms).
EXTRAPOLATE_FROM_S = 0.001
# A robot state's sphere centres this close to the model's are the model's robot.
SPHERE_MATCH_M = 1e-3

_SIA5D_SPHERE_FILE = "sia5d_spheres.json"

# Below this |cos(pitch)| the roll and yaw axes coincide and only their sum/difference is defined.
_GIMBAL_EPS = 1e-9


def _frozen_array(values: ArrayLike, shape: tuple[int, ...], what: str) -> FloatArray:
    """Copy ``values`` into a read-only float array of the given shape (-1 = any length)."""
    array = np.array(values, dtype=np.float64)
    if array.ndim != len(shape) or any(
        s not in (-1, a) for s, a in zip(shape, array.shape, strict=True)
    ):
        raise ValueError(f"{what} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be finite")
    array.setflags(write=False)
    return array


def _skew(v: FloatArray) -> FloatArray:
    """Cross-product matrices of a stack of vectors (..., 3) -> (..., 3, 3)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rpy_to_matrix(rpy: ArrayLike) -> FloatArray:
    """Rotation matrix of URDF fixed-axis roll, pitch, yaw."""
    roll, pitch, yaw = np.asarray(rpy, dtype=np.float64)
    return rotation_from_rpy(float(roll), float(pitch), float(yaw))


def matrix_to_rpy(rotation: ArrayLike) -> FloatArray:
    """Inverse of :func:`rpy_to_matrix`; at gimbal lock the roll is set to zero."""
    r = np.asarray(rotation, dtype=np.float64)
    cos_pitch = math.hypot(r[0, 0], r[1, 0])
    pitch = math.atan2(-r[2, 0], cos_pitch)
    if cos_pitch > _GIMBAL_EPS:
        roll = math.atan2(r[2, 1], r[2, 2])
        yaw = math.atan2(r[1, 0], r[0, 0])
    else:
        # With pitch = +-pi/2 only yaw -+ roll is observable; put it all into yaw.
        roll = 0.0
        yaw = math.atan2(-r[0, 1], r[1, 1])
    return np.array([roll, pitch, yaw])


def rotation_about_axis(axis: ArrayLike, angle: float) -> FloatArray:
    """Rotation matrix of ``angle`` radians about ``axis`` (normalised here)."""
    unit = np.asarray(axis, dtype=np.float64)
    k = _skew(unit / np.linalg.norm(unit))
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k


def transform_from_xyz_rpy(xyz: ArrayLike, rpy: ArrayLike) -> FloatArray:
    """Homogeneous 4x4 transform from a translation and URDF roll-pitch-yaw."""
    transform = np.eye(4)
    transform[:3, :3] = rpy_to_matrix(rpy)
    transform[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return transform


@dataclass(frozen=True, eq=False)
class Joint:
    """A revolute joint: pose of the child frame in the parent frame at q = 0, axis and limits.

    ``lower``/``upper`` may be infinite (a URDF ``continuous`` joint).
    """

    name: str
    origin_xyz: FloatArray
    origin_rpy: FloatArray
    axis: FloatArray
    lower: float
    upper: float
    velocity_limit: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_xyz", _frozen_array(self.origin_xyz, (3,), "origin_xyz"))
        object.__setattr__(self, "origin_rpy", _frozen_array(self.origin_rpy, (3,), "origin_rpy"))
        axis = np.asarray(self.axis, dtype=np.float64)
        norm = float(np.linalg.norm(axis)) if axis.shape == (3,) else 0.0
        if not norm > 0.0 or not math.isfinite(norm):
            raise ValueError(f"joint {self.name!r}: axis must be a non-zero 3-vector")
        object.__setattr__(self, "axis", _frozen_array(axis / norm, (3,), "axis"))
        if math.isnan(self.lower) or math.isnan(self.upper) or self.lower > self.upper:
            raise ValueError(f"joint {self.name!r}: need lower <= upper")
        if not self.velocity_limit > 0.0:
            raise ValueError(f"joint {self.name!r}: velocity_limit must be positive")

    @property
    def origin(self) -> FloatArray:
        """Child frame pose in the parent frame at q = 0 (4x4)."""
        return transform_from_xyz_rpy(self.origin_xyz, self.origin_rpy)


@dataclass(frozen=True, eq=False)
class LinkGeometry:
    """Collision spheres of one link, centres (M, 3) in the link frame and radii (M,)."""

    centres: FloatArray
    radii: FloatArray

    def __post_init__(self) -> None:
        centres = _frozen_array(np.reshape(self.centres, (-1, 3)), (-1, 3), "centres")
        radii = _frozen_array(np.reshape(self.radii, (-1,)), (-1,), "radii")
        if len(centres) != len(radii):
            raise ValueError("centres and radii must have the same length")
        if np.any(radii < 0.0):
            raise ValueError("radii must be non-negative")
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "radii", radii)

    def __len__(self) -> int:
        return len(self.radii)


@dataclass(frozen=True, eq=False)
class RobotModel:
    """Serial revolute chain with per-link collision spheres, a tool frame and a base pose.

    ``link_names[0]`` is the base link; ``link_names[i + 1]`` is the child of ``joints[i]``.
    ``link_geometry`` is indexed like ``link_names``.  ``tool_transform`` is the fixed pose of the
    tool frame (``tool_name``) in the last link; ``base_transform`` is the base link pose in the
    cell frame.  Arrays of joint values may carry leading batch dimensions (..., n_joints).
    """

    name: str
    joints: tuple[Joint, ...]
    link_names: tuple[str, ...]
    link_geometry: tuple[LinkGeometry, ...]
    tool_transform: FloatArray = field(default_factory=lambda: np.eye(4))
    base_transform: FloatArray = field(default_factory=lambda: np.eye(4))
    tool_name: str = "tool0"
    # Caches derived once from the fields above; the model is immutable so they never go stale.
    _origins: FloatArray = field(init=False, repr=False)
    _axes: FloatArray = field(init=False, repr=False)
    _axis_k: FloatArray = field(init=False, repr=False)
    _axis_k2: FloatArray = field(init=False, repr=False)
    _lower: FloatArray = field(init=False, repr=False)
    _upper: FloatArray = field(init=False, repr=False)
    _velocity: FloatArray = field(init=False, repr=False)
    _sphere_local: FloatArray = field(init=False, repr=False)
    _sphere_radii: FloatArray = field(init=False, repr=False)
    _sphere_link: IntArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.joints)
        if n == 0:
            raise ValueError("a robot model needs at least one joint")
        if len(self.link_names) != n + 1 or len(self.link_geometry) != n + 1:
            raise ValueError("need one link name and one link geometry per joint plus the base")
        for name in ("tool_transform", "base_transform"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), (4, 4), name))
        axes = np.array([joint.axis for joint in self.joints])
        skew = _skew(axes)
        self._cache("_origins", np.array([joint.origin for joint in self.joints]))
        self._cache("_axes", axes)
        self._cache("_axis_k", skew)
        self._cache("_axis_k2", skew @ skew)
        self._cache("_lower", np.array([joint.lower for joint in self.joints]))
        self._cache("_upper", np.array([joint.upper for joint in self.joints]))
        self._cache("_velocity", np.array([joint.velocity_limit for joint in self.joints]))
        self._cache("_sphere_local", np.concatenate([g.centres for g in self.link_geometry]))
        self._cache("_sphere_radii", np.concatenate([g.radii for g in self.link_geometry]))
        link_of_sphere = [
            np.full(len(g), i, dtype=np.intp) for i, g in enumerate(self.link_geometry)
        ]
        self._cache("_sphere_link", np.concatenate(link_of_sphere))

    def _cache(self, name: str, value: np.ndarray) -> None:
        # Read-only, so the arrays handed out by the properties cannot corrupt the model.
        value.setflags(write=False)
        object.__setattr__(self, name, value)

    # ----------------------------------------------------------------------------- properties
    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(joint.name for joint in self.joints)

    @property
    def lower_limits(self) -> FloatArray:
        return self._lower

    @property
    def upper_limits(self) -> FloatArray:
        return self._upper

    @property
    def velocity_limits(self) -> FloatArray:
        return self._velocity

    @property
    def sphere_radii(self) -> FloatArray:
        """Radii of all collision spheres, in the order returned by :meth:`link_spheres`."""
        return self._sphere_radii

    @property
    def sphere_link_index(self) -> IntArray:
        """Link index of every collision sphere (0 = base link)."""
        return self._sphere_link

    def with_base_transform(self, base_transform: ArrayLike) -> RobotModel:
        """The same robot mounted at another pose in the cell."""
        return replace(self, base_transform=np.asarray(base_transform, dtype=np.float64))

    def mounted_as(self, q: ArrayLike, tcp_pose: ArrayLike) -> RobotModel:
        """The same robot mounted where a robot whose joints `q` put its TCP at `tcp_pose`
        stands (a robot state's joints and TCP pose)."""
        base = np.asarray(tcp_pose, dtype=np.float64) @ np.linalg.inv(self.tcp_pose(q))
        return self.with_base_transform(base)

    def describes(self, q: ArrayLike, centres: ArrayLike) -> bool:
        """Whether a robot state's link sphere centres (N, 3) at joints `q` are this model's
        (mounted as the state says, `mounted_as`) within `SPHERE_MATCH_M`: where they are
        not (another robot, another tool frame, a gripper's spheres) the model cannot say
        where they go next. Radii are the state's to choose (a payload, padding)."""
        centres = np.asarray(centres, dtype=np.float64)
        modelled = self.link_spheres(q)[0]
        return modelled.shape == centres.shape and bool(
            np.allclose(modelled, centres, rtol=0.0, atol=SPHERE_MATCH_M)
        )

    # ----------------------------------------------------------------------------- kinematics
    def _as_q(self, q: ArrayLike) -> FloatArray:
        q_array = np.asarray(q, dtype=np.float64)
        if q_array.ndim == 0 or q_array.shape[-1] != self.n_joints:
            raise ValueError(f"expected joint values (..., {self.n_joints}), got {q_array.shape}")
        return q_array

    def link_transforms(self, q: ArrayLike) -> FloatArray:
        """Pose of every link frame in the cell frame, (..., n_links, 4, 4), base link first."""
        q_array = self._as_q(q)
        sin, cos = np.sin(q_array)[..., None, None], np.cos(q_array)[..., None, None]
        # Rodrigues' formula for all joints at once.
        joint_motion = np.zeros((*q_array.shape, 4, 4))
        joint_motion[..., :3, :3] = np.eye(3) + sin * self._axis_k + (1.0 - cos) * self._axis_k2
        joint_motion[..., 3, 3] = 1.0
        local = self._origins @ joint_motion
        frames = np.empty((*q_array.shape[:-1], self.n_joints + 1, 4, 4))
        frames[..., 0, :, :] = self.base_transform
        for i in range(self.n_joints):
            frames[..., i + 1, :, :] = frames[..., i, :, :] @ local[..., i, :, :]
        return frames

    def tcp_pose(self, q: ArrayLike) -> FloatArray:
        """Pose of the tool frame in the cell frame, (..., 4, 4)."""
        return self.link_transforms(q)[..., -1, :, :] @ self.tool_transform

    def link_spheres(self, q: ArrayLike) -> tuple[FloatArray, FloatArray, IntArray]:
        """All collision spheres in the cell frame: centres (..., N, 3), radii (N,), link (N,)."""
        frames = self.link_transforms(q)[..., self._sphere_link, :, :]
        centres = (
            np.einsum("...nij,nj->...ni", frames[..., :3, :3], self._sphere_local)
            + frames[..., :3, 3]
        )
        return centres, self._sphere_radii, self._sphere_link

    def point_jacobian(
        self, q: ArrayLike, link_index: int | ArrayLike, point_cell: ArrayLike
    ) -> FloatArray:
        """Position Jacobian d(point)/dq of points rigidly attached to links, (..., 3, n_joints).

        ``q`` is a single configuration.  ``point_cell`` (3,) or (P, 3) is given in the cell frame
        at ``q``; ``link_index`` (int or (P,)) names the carrying link (0 = base, never moves).
        Joint i moves link i + 1 and everything after it, so columns i >= link_index are zero.
        """
        q_array = self._as_q(q)
        if q_array.ndim != 1:
            raise ValueError("point_jacobian takes a single configuration")
        points = np.asarray(point_cell, dtype=np.float64)
        links = np.asarray(link_index)
        if points.shape[-1:] != (3,) or not np.issubdtype(links.dtype, np.integer):
            raise ValueError("need points (..., 3) and integer link indices")
        if np.any(links < 0) or np.any(links > self.n_joints):
            raise ValueError(f"link_index must lie in [0, {self.n_joints}]")
        frames = self.link_transforms(q_array)[1:]
        axes_cell = np.einsum("nij,nj->ni", frames[:, :3, :3], self._axes)
        lever = points[..., None, :] - frames[:, :3, 3]
        columns = np.cross(axes_cell, lever)
        moves = np.arange(self.n_joints) < links[..., None]
        return np.swapaxes(columns * moves[..., None], -1, -2)

    # ----------------------------------------------------------------------------- limits
    def clip_to_limits(self, q: ArrayLike) -> FloatArray:
        """Joint values clipped into the position limits."""
        return np.clip(self._as_q(q), self._lower, self._upper)

    def within_limits(self, q: ArrayLike, tolerance: float = 0.0) -> bool:
        """True when every joint value (of every configuration given) is inside its limits."""
        q_array = self._as_q(q)
        inside = (q_array >= self._lower - tolerance) & (q_array <= self._upper + tolerance)
        return bool(np.all(inside))


def joints_moved_on(q: ArrayLike, q_dot: ArrayLike, gap_s: float) -> FloatArray | None:
    """A robot state's joints moved on by its joint velocities over `gap_s`, for frames
    captured that long after it; None within `EXTRAPOLATE_FROM_S`, where the state's own
    link spheres are those of the frames' instant (lockstep)."""
    if abs(gap_s) < EXTRAPOLATE_FROM_S:
        return None
    return np.asarray(q, dtype=np.float64) + np.asarray(q_dot, dtype=np.float64) * gap_s


# --------------------------------------------------------------------------------- sphere data
def read_sphere_json(data: Mapping[str, Any], link_names: Sequence[str]) -> list[LinkGeometry]:
    """Link geometries, ordered like ``link_names``, from a parsed sphere file.

    Every link must be listed (possibly with no spheres): a missing link would silently make
    part of the robot invisible to the safety function.
    """
    if data.get("format") != SPHERE_FILE_FORMAT:
        raise ValueError(f"unsupported sphere file format {data.get('format')!r}")
    links = data.get("links", {})
    missing = [name for name in link_names if name not in links]
    if missing:
        raise ValueError(f"sphere file lacks links {missing}")
    return [
        LinkGeometry(np.reshape(links[name]["centres"], (-1, 3)), links[name]["radii"])
        for name in link_names
    ]


@functools.lru_cache(maxsize=1)
def _sia5d_sphere_data() -> dict[str, Any]:
    resource = importlib.resources.files(__package__).joinpath("robots", _SIA5D_SPHERE_FILE)
    return json.loads(resource.read_text(encoding="utf-8"))


# Yaskawa Motoman SIA5D, from the ROS-Industrial motoman_sia5d_support description:
# (name, child link, origin xyz, axis, lower, upper, velocity limit); all origin rpy are zero.
_SIA5D_JOINTS = (
    ("joint_s", "link_s", (0.0, 0.0, 0.31), (0, 0, 1), -3.14159274, 3.14159274, 3.4906586),
    ("joint_l", "link_l", (0.0, 0.0, 0.0), (0, 1, 0), -1.91986223, 1.91986223, 3.4906586),
    ("joint_e", "link_e", (0.0, 0.0, 0.27), (0, 0, 1), -2.96705981, 2.96705981, 3.4906586),
    ("joint_u", "link_u", (0.085, 0.0, 0.0), (0, -1, 0), -1.57079637, 2.007128695, 3.4906586),
    ("joint_r", "link_r", (0.27, 0.0, 0.06), (-1, 0, 0), -1.57079637, 1.57079637, 3.4906586),
    ("joint_b", "link_b", (0.0, 0.0, 0.0), (0, -1, 0), -1.91986223, 1.91986223, 4.01425739),
    ("joint_t", "link_t", (0.134, 0.0, 0.0), (-1, 0, 0), -1.57079637, 1.57079637, 6.10865255),
)
_SIA5D_TOOL_XYZ = (0.011, 0.0, 0.0)
_SIA5D_TOOL_RPY = (-1.57079637, -1.57079637, -1.57079637)


def sia5d(*, base_transform: ArrayLike | None = None) -> RobotModel:
    """The Yaskawa Motoman SIA5D with collision spheres from ``robots/sia5d_spheres.json``."""
    joints = tuple(
        Joint(name, xyz, (0.0, 0.0, 0.0), axis, lower, upper, velocity)
        for name, _, xyz, axis, lower, upper, velocity in _SIA5D_JOINTS
    )
    link_names = ("base_link", *(spec[1] for spec in _SIA5D_JOINTS))
    geometry = read_sphere_json(_sia5d_sphere_data(), link_names)
    return RobotModel(
        name="motoman_sia5d",
        joints=joints,
        link_names=link_names,
        link_geometry=tuple(geometry),
        tool_transform=transform_from_xyz_rpy(_SIA5D_TOOL_XYZ, _SIA5D_TOOL_RPY),
        base_transform=np.eye(4) if base_transform is None else np.asarray(base_transform),
        tool_name="tool0",
    )
