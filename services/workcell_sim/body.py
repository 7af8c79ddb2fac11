"""Articulated capsule model of a person, shared by the procedural worker and the mocap replay.

A pose is twelve keypoints in the cell frame (metres, z up). Keypoints are *internal* points on
the axes of the body segments (joint centres, the chest axis, the head centre), not points on
the skin: each capsule's radius is what puts the surface where a sensor would see it.

Keypoint conventions (both motion sources honour them):

- ``head``: centre of the head sphere.
- ``neck``: base of the neck on the spine axis, a little above the line between the shoulders.
- ``sternum``: the torso axis at mid-chest height, about 0.13 m below the shoulder line.
- ``pelvis``: the torso axis between the hip joints.
- ``*_shoulder``, ``*_elbow``, ``*_wrist``: joint centres.
- ``*_hand``: the middle of the palm, ``HAND_CENTRE_FRACTION`` of the hand length from the
  wrist towards the fingertips.

Legs are not modelled: in this cell they are below the table top, where no sensor looks.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

KEYPOINTS: tuple[str, ...] = (
    "head",
    "neck",
    "sternum",
    "pelvis",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "l_hand",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "r_hand",
)
KEYPOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(KEYPOINTS)}

# Where the palm centre sits along the wrist-to-fingertip line.
HAND_CENTRE_FRACTION = 0.4

# Standing keypoint heights above the floor as fractions of stature (adult anthropometric
# tables, rounded); for a 1.75 m person at an 0.80 m table they give shoulders ~0.65 m,
# pelvis ~0.15 m and head centre ~0.85 m above the table top.
STANDING_HEIGHT_FRACTION: dict[str, float] = {
    "head": 0.943,
    "neck": 0.869,
    "shoulder": 0.829,
    "sternum": 0.754,
    "pelvis": 0.543,
}

Material = Literal["skin", "cloth"]


@dataclass(frozen=True, eq=False)
class BodyPose:
    """Keypoints of one instant, rows in ``KEYPOINTS`` order, cell frame, metres."""

    points: NDArray[np.float64]

    def __post_init__(self) -> None:
        points = np.array(self.points, dtype=float)
        if points.shape != (len(KEYPOINTS), 3):
            raise ValueError(f"a pose is ({len(KEYPOINTS)}, 3), got {points.shape}")
        if not np.isfinite(points).all():
            raise ValueError("a pose must be finite")
        points.setflags(write=False)
        object.__setattr__(self, "points", points)

    @property
    def names(self) -> tuple[str, ...]:
        return KEYPOINTS

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.points[KEYPOINT_INDEX[name]]

    def __array__(self, dtype: object = None, copy: bool | None = None) -> NDArray[np.float64]:
        return np.array(self.points, dtype=dtype)

    def as_dict(self) -> dict[str, NDArray[np.float64]]:
        return {name: self.points[i] for i, name in enumerate(KEYPOINTS)}

    def translated(self, offset: ArrayLike) -> BodyPose:
        return BodyPose(self.points + np.asarray(offset, dtype=float))

    @classmethod
    def from_dict(cls, points: dict[str, ArrayLike]) -> BodyPose:
        missing = [name for name in KEYPOINTS if name not in points]
        if missing:
            raise ValueError(f"pose lacks keypoints {missing}")
        return cls(np.array([np.asarray(points[name], dtype=float) for name in KEYPOINTS]))


@dataclass(frozen=True)
class BodyDimensions:
    """Segment lengths and capsule radii of one person (metres); defaults: a 1.75 m adult."""

    stature: float = 1.75
    shoulder_width: float = 0.38  # between the shoulder joint centres
    upper_arm_length: float = 0.32
    forearm_length: float = 0.255
    hand_length: float = 0.19  # wrist to fingertip
    head_radius: float = 0.10
    neck_radius: float = 0.055
    chest_radius: float = 0.11
    abdomen_radius: float = 0.125
    hip_half_width: float = 0.075
    hip_radius: float = 0.11
    upper_arm_radius: float = 0.05
    forearm_radius: float = 0.04
    hand_radius: float = 0.035
    sleeves_rolled: bool = False

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "sleeves_rolled" and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{f.name} must be positive, got {value}")

    @property
    def hand_centre_offset(self) -> float:
        """Distance from the wrist to the ``hand`` keypoint."""
        return HAND_CENTRE_FRACTION * self.hand_length

    @property
    def arm_reach(self) -> float:
        """Shoulder to ``hand`` keypoint with the elbow and wrist straight."""
        return self.upper_arm_length + self.forearm_length + self.hand_centre_offset

    def standing_height(self, part: str) -> float:
        """Height above the floor of a torso keypoint (``shoulder`` for both shoulders)."""
        return STANDING_HEIGHT_FRACTION[part] * self.stature

    def scaled(self, factor: float) -> BodyDimensions:
        """Every length times ``factor`` (a geometrically similar person)."""
        values = {
            f.name: getattr(self, f.name) * factor
            for f in fields(self)
            if f.name != "sleeves_rolled"
        }
        return replace(self, **values)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> BodyDimensions:
        """A plausible random adult: stature 1.55-1.95 m, then per-segment proportions jitter."""
        stature = float(np.clip(rng.normal(1.72, 0.08), 1.55, 1.95))
        base = cls().scaled(stature / cls.stature)
        values: dict[str, float | bool] = {"stature": stature}
        for f in fields(cls):
            if f.name in ("stature", "sleeves_rolled"):
                continue
            # Girth varies between people more than bone length does.
            spread = 0.08 if f.name.endswith("radius") else 0.04
            jitter = float(np.clip(rng.normal(1.0, spread), 1.0 - 2 * spread, 1.0 + 2 * spread))
            values[f.name] = getattr(base, f.name) * jitter
        values["sleeves_rolled"] = bool(rng.random() < 0.3)
        return replace(base, **values)


class Capsules(NamedTuple):
    """Capsule i is the set of points within ``radii[i]`` of the segment ``a[i]``-``b[i]``."""

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    radii: NDArray[np.float64]
    names: tuple[str, ...]
    materials: tuple[Material, ...]


def _unit(v: NDArray[np.float64], fallback: NDArray[np.float64]) -> NDArray[np.float64]:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else fallback


def _hand_tip(
    wrist: NDArray[np.float64], hand: NDArray[np.float64], dims: BodyDimensions
) -> NDArray[np.float64]:
    """End of the hand capsule's axis: the rounded cap then ends at the fingertips."""
    direction = _unit(hand - wrist, np.array([0.0, 0.0, -1.0]))
    return wrist + direction * max(dims.hand_length - dims.hand_radius, 0.0)


def body_capsules(pose: BodyPose | ArrayLike, dims: BodyDimensions | None = None) -> Capsules:
    """Capsules of the body at ``pose``; the head is a zero-length capsule (a sphere).

    Lengths of the torso capsules come from ``dims`` rather than from the shoulder positions, so
    a shrug or a protracted shoulder does not stretch the chest.
    """
    dims = dims or BodyDimensions()
    p = pose if isinstance(pose, BodyPose) else BodyPose(np.asarray(pose, dtype=float))
    lateral = _unit(p["r_shoulder"] - p["l_shoulder"], np.array([0.0, 1.0, 0.0]))
    chest = 0.5 * (0.5 * (p["l_shoulder"] + p["r_shoulder"]) + p["sternum"])
    chest_half = 0.3 * dims.shoulder_width
    forearm_material: Material = "skin" if dims.sleeves_rolled else "cloth"

    rows: list[tuple[str, NDArray[np.float64], NDArray[np.float64], float, Material]] = [
        ("head", p["head"], p["head"], dims.head_radius, "skin"),
        ("neck", p["neck"], 0.5 * (p["neck"] + p["head"]), dims.neck_radius, "skin"),
        (
            "chest",
            chest - lateral * chest_half,
            chest + lateral * chest_half,
            dims.chest_radius,
            "cloth",
        ),
        (
            "abdomen",
            p["sternum"],
            p["sternum"] + 0.65 * (p["pelvis"] - p["sternum"]),
            dims.abdomen_radius,
            "cloth",
        ),
        (
            "hips",
            p["pelvis"] - lateral * dims.hip_half_width,
            p["pelvis"] + lateral * dims.hip_half_width,
            dims.hip_radius,
            "cloth",
        ),
    ]
    for side in ("l", "r"):
        shoulder, elbow = p[f"{side}_shoulder"], p[f"{side}_elbow"]
        wrist, hand = p[f"{side}_wrist"], p[f"{side}_hand"]
        rows += [
            (f"{side}_upper_arm", shoulder, elbow, dims.upper_arm_radius, "cloth"),
            (f"{side}_forearm", elbow, wrist, dims.forearm_radius, forearm_material),
            (f"{side}_hand", wrist, _hand_tip(wrist, hand, dims), dims.hand_radius, "skin"),
        ]
    return Capsules(
        a=np.array([r[1] for r in rows]),
        b=np.array([r[2] for r in rows]),
        radii=np.array([r[3] for r in rows]),
        names=tuple(r[0] for r in rows),
        materials=tuple(r[4] for r in rows),
    )
