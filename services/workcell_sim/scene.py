"""The simulated workcell: layout, static primitives, per-frame bodies and their labels.

Every primitive the renderer draws carries an integer object id (int16, 0 = nothing hit).
Each id has a class, a temperature and an instance number in a `LabelTable`, so one id image
per camera yields both the thermal image and the ground truth.

Id ranges are fixed so that ids mean the same thing in every frame:

- 1 .. 999: static scene (floor, table, parts boxes, mannequin, coat rack);
- 1000 + i: robot sphere i;
- 2000 + 100 w + j: capsule j of worker w;
- 3500 + 20 k + j: primitive j of tool k (capsules first, then boxes).

Regions 0..5 are the parts boxes in row-major order: row 0 nearest the robot (x = 0.45),
columns by increasing y (-0.30, 0.0, 0.30). A region is a box's footprint from the table top
up to 0.25 m above its rim.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.geometry import Capsules, FloatArray, Spheres, rotation_from_rpy

IdArray = NDArray[np.int16]

MAX_OBJECT_ID = 4096
STATIC_ID_LIMIT = 1000
ROBOT_ID_BASE = 1000
ROBOT_MAX_SPHERES = 500
WORKER_ID_BASE = 2000
WORKER_ID_STRIDE = 100
MAX_WORKERS = 15
TOOL_ID_BASE = 3500
TOOL_ID_STRIDE = 20
MAX_TOOLS = 29

# Typical surface temperatures (deg C), from the design's reference numbers.
SKIN_C = 34.5
CLOTH_C = 30.0
ROBOT_LINK_C = 27.0
ROBOT_MOTOR_C = 45.0
TABLE_C = 22.0
FLOOR_C = 21.0
PARTS_BOX_C = 23.0
DECOY_C = 22.0
TOOL_C = 23.0


class ObjectClass(IntEnum):
    """What a primitive is; NONE marks pixels that hit nothing."""

    NONE = 0
    STATIC = 1
    ROBOT = 2
    ROBOT_MOTOR = 3
    WORKER = 4
    TOOL = 5
    MANNEQUIN = 6
    COAT_RACK = 7


class Material(IntEnum):
    """Surface of a worker capsule, which sets its default temperature."""

    SKIN = 0
    CLOTH = 1


# ---------------------------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CellLayout:
    """Dimensions of the cell in metres, cell frame (table top at z = 0)."""

    table_min_xy: tuple[float, float] = (-0.35, -0.75)
    table_max_xy: tuple[float, float] = (0.95, 0.75)
    table_thickness: float = 0.04
    leg_size: float = 0.05
    floor_z: float = -0.80
    box_centres_xy: tuple[tuple[float, float], ...] = (
        (0.45, -0.30),
        (0.45, 0.0),
        (0.45, 0.30),
        (0.70, -0.30),
        (0.70, 0.0),
        (0.70, 0.30),
    )
    box_size: tuple[float, float, float] = (0.16, 0.20, 0.08)
    box_wall: float = 0.01
    region_height_above_rim: float = 0.25
    worker_station_xy: tuple[float, float] = (1.15, 0.0)
    worker_yaw: float = float(np.pi)  # facing -x, towards the robot
    worker_height: float = 1.75
    mannequin_xy: tuple[float, float] = (1.35, -0.95)
    coat_rack_xy: tuple[float, float] = (1.45, 0.95)
    ambient_c: float = 22.0

    @property
    def region_count(self) -> int:
        return len(self.box_centres_xy)

    def region_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper corners (R, 3) of every region's volume."""
        centres = np.asarray(self.box_centres_xy, dtype=np.float64)
        half = np.array(self.box_size[:2]) / 2.0
        top = self.box_size[2] + self.region_height_above_rim
        lower = np.column_stack((centres - half, np.zeros(len(centres))))
        upper = np.column_stack((centres + half, np.full(len(centres), top)))
        return lower, upper

    def regions_of_points(self, points: ArrayLike) -> NDArray[np.intp]:
        """Region index of each point (N, 3), -1 outside every region."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        lower, upper = self.region_bounds()
        inside = np.all((p[:, None, :] >= lower) & (p[:, None, :] <= upper), axis=-1)
        # Regions do not overlap, so the first match is the only one.
        return np.where(inside.any(axis=1), np.argmax(inside, axis=1), -1)

    def region_of_point(self, point: ArrayLike) -> int:
        """Region index of one point, -1 outside every region."""
        return int(self.regions_of_points(point)[0])


def default_layout() -> CellLayout:
    """The reference cell described in the design."""
    return CellLayout()


def region_of_point(point: ArrayLike, layout: CellLayout | None = None) -> int:
    """Region index of one point in the (default) layout, -1 outside every region."""
    return (layout or default_layout()).region_of_point(point)


# ---------------------------------------------------------------------------------------------
# Primitive kinds the renderer needs beyond spheres and capsules
# ---------------------------------------------------------------------------------------------


def _readonly(values: ArrayLike, shape: tuple[int, ...], dtype: type = np.float64) -> NDArray:
    array = np.array(values, dtype=dtype, copy=True).reshape(shape)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class OrientedBoxes:
    """N boxes: centres (N, 3), half extents (N, 3), rotations box-to-cell (N, 3, 3)."""

    centres: FloatArray
    half_extents: FloatArray
    rotations: FloatArray

    def __post_init__(self) -> None:
        centres = np.asarray(self.centres, dtype=np.float64).reshape(-1, 3)
        count = len(centres)
        object.__setattr__(self, "centres", _readonly(centres, (count, 3)))
        object.__setattr__(self, "half_extents", _readonly(self.half_extents, (count, 3)))
        object.__setattr__(self, "rotations", _readonly(self.rotations, (count, 3, 3)))

    def __len__(self) -> int:
        return len(self.centres)

    @classmethod
    def empty(cls) -> OrientedBoxes:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3)))


@dataclass(frozen=True, eq=False)
class Planes:
    """N infinite planes through points (N, 3) with unit normals (N, 3)."""

    points: FloatArray
    normals: FloatArray

    def __post_init__(self) -> None:
        points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        normals = np.asarray(self.normals, dtype=np.float64).reshape(-1, 3)
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        object.__setattr__(self, "points", _readonly(points, points.shape))
        object.__setattr__(self, "normals", _readonly(normals, points.shape))

    def __len__(self) -> int:
        return len(self.points)


def _no_spheres() -> Spheres:
    return Spheres(np.zeros((0, 3)), np.zeros(0))


def _no_capsules() -> Capsules:
    return Capsules(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


def _no_planes() -> Planes:
    return Planes(np.zeros((0, 3)), np.zeros((0, 3)))


def _no_ids() -> IdArray:
    return np.zeros(0, dtype=np.int16)


_SHAPE_FIELDS = (
    ("spheres", "sphere_ids"),
    ("capsules", "capsule_ids"),
    ("cylinders", "cylinder_ids"),
    ("boxes", "box_ids"),
    ("planes", "plane_ids"),
)


@dataclass(frozen=True, eq=False)
class ShapeSet:
    """Primitives of every kind the renderer draws, each kind with its object ids.

    `cylinders` reuses `Capsules` for its geometry but has flat ends.
    """

    spheres: Spheres = field(default_factory=_no_spheres)
    sphere_ids: IdArray = field(default_factory=_no_ids)
    capsules: Capsules = field(default_factory=_no_capsules)
    capsule_ids: IdArray = field(default_factory=_no_ids)
    cylinders: Capsules = field(default_factory=_no_capsules)
    cylinder_ids: IdArray = field(default_factory=_no_ids)
    boxes: OrientedBoxes = field(default_factory=OrientedBoxes.empty)
    box_ids: IdArray = field(default_factory=_no_ids)
    planes: Planes = field(default_factory=_no_planes)
    plane_ids: IdArray = field(default_factory=_no_ids)

    def __post_init__(self) -> None:
        for shapes_name, ids_name in _SHAPE_FIELDS:
            shapes = getattr(self, shapes_name)
            ids = _readonly(getattr(self, ids_name), (-1,), np.int16)
            if len(ids) != len(shapes):
                raise ValueError(f"ShapeSet: {len(shapes)} {shapes_name} but {len(ids)} ids")
            object.__setattr__(self, ids_name, ids)

    def __len__(self) -> int:
        return sum(len(getattr(self, ids_name)) for _, ids_name in _SHAPE_FIELDS)


# ---------------------------------------------------------------------------------------------
# Labels
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneObject:
    """Labels of one primitive id."""

    object_id: int
    object_class: ObjectClass
    temperature_c: float
    instance: int = -1
    name: str = ""


@dataclass(frozen=True, eq=False)
class LabelTable:
    """Per-id lookup arrays of length MAX_OBJECT_ID; index 0 is the empty background."""

    object_class: NDArray[np.int8]
    temperature_c: NDArray[np.float32]
    instance: NDArray[np.int16]

    @classmethod
    def from_objects(cls, objects: tuple[SceneObject, ...], ambient_c: float) -> LabelTable:
        object_class = np.zeros(MAX_OBJECT_ID, dtype=np.int8)
        temperature = np.full(MAX_OBJECT_ID, ambient_c, dtype=np.float32)
        instance = np.full(MAX_OBJECT_ID, -1, dtype=np.int16)
        for obj in objects:
            object_class[obj.object_id] = obj.object_class
            temperature[obj.object_id] = obj.temperature_c
            instance[obj.object_id] = obj.instance
        return cls(object_class, temperature, instance)

    def with_ids(
        self,
        ids: ArrayLike,
        object_class: ArrayLike,
        temperature_c: ArrayLike,
        instance: ArrayLike,
    ) -> LabelTable:
        """A copy with the given ids (re)labelled; used to add the per-frame bodies."""
        index = np.asarray(ids, dtype=np.intp)
        classes = self.object_class.copy()
        temperatures = self.temperature_c.copy()
        instances = self.instance.copy()
        classes[index] = object_class
        temperatures[index] = temperature_c
        instances[index] = instance
        return LabelTable(classes, temperatures, instances)

    def classes_of(self, id_image: ArrayLike) -> NDArray[np.int8]:
        """ObjectClass values of an id image."""
        return self.object_class.take(np.asarray(id_image, dtype=np.intp))


# ---------------------------------------------------------------------------------------------
# Static scene
# ---------------------------------------------------------------------------------------------


class _ShapeCollector:
    """Collects labelled primitives and assigns consecutive ids from a base."""

    def __init__(self, first_id: int, id_limit: int) -> None:
        self._next_id = first_id
        self._limit = id_limit
        self._shapes: dict[str, list[tuple[int, tuple]]] = {
            k: [] for k in ("sphere", "capsule", "cylinder", "box", "plane")
        }
        self.objects: list[SceneObject] = []

    def _add(self, kind: str, params: tuple, label: SceneObject) -> int:
        if self._next_id >= self._limit:
            raise ValueError(f"scene: more primitives than ids below {self._limit}")
        object_id = self._next_id
        self._next_id += 1
        self._shapes[kind].append((object_id, params))
        self.objects.append(replace(label, object_id=object_id))
        return object_id

    def sphere(self, centre: ArrayLike, radius: float, label: SceneObject) -> int:
        return self._add("sphere", (centre, radius), label)

    def capsule(self, a: ArrayLike, b: ArrayLike, radius: float, label: SceneObject) -> int:
        return self._add("capsule", (a, b, radius), label)

    def cylinder(self, a: ArrayLike, b: ArrayLike, radius: float, label: SceneObject) -> int:
        return self._add("cylinder", (a, b, radius), label)

    def box(
        self,
        centre: ArrayLike,
        half_extents: ArrayLike,
        label: SceneObject,
        rotation: ArrayLike | None = None,
    ) -> int:
        rotation = np.eye(3) if rotation is None else rotation
        return self._add("box", (centre, half_extents, rotation), label)

    def plane(self, point: ArrayLike, normal: ArrayLike, label: SceneObject) -> int:
        return self._add("plane", (point, normal), label)

    def _stacked(self, kind: str, index: int, tail: tuple[int, ...]) -> FloatArray:
        """Parameter `index` of every `kind` primitive, stacked to (N, *tail)."""
        rows = [np.asarray(params[index], dtype=np.float64) for _, params in self._shapes[kind]]
        return np.array(rows).reshape((len(rows), *tail))

    def _segments(self, kind: str) -> Capsules:
        return Capsules(*(self._stacked(kind, k, tail) for k, tail in enumerate(((3,), (3,), ()))))

    def _ids(self, kind: str) -> IdArray:
        return np.array([object_id for object_id, _ in self._shapes[kind]], dtype=np.int16)

    def shape_set(self) -> ShapeSet:
        box_tails = ((3,), (3,), (3, 3))
        return ShapeSet(
            spheres=Spheres(self._stacked("sphere", 0, (3,)), self._stacked("sphere", 1, ())),
            sphere_ids=self._ids("sphere"),
            capsules=self._segments("capsule"),
            capsule_ids=self._ids("capsule"),
            cylinders=self._segments("cylinder"),
            cylinder_ids=self._ids("cylinder"),
            boxes=OrientedBoxes(*(self._stacked("box", k, t) for k, t in enumerate(box_tails))),
            box_ids=self._ids("box"),
            planes=Planes(self._stacked("plane", 0, (3,)), self._stacked("plane", 1, (3,))),
            plane_ids=self._ids("plane"),
        )


@dataclass(frozen=True, eq=False)
class StaticScene:
    """The static primitives of a layout and the labels of their ids."""

    layout: CellLayout
    shapes: ShapeSet
    objects: tuple[SceneObject, ...]
    labels: LabelTable


def _label(
    object_class: ObjectClass, temperature_c: float, name: str, instance: int = -1
) -> SceneObject:
    """A label template; the collector fills in the id."""
    return SceneObject(0, object_class, temperature_c, instance, name)


def _add_table(collector: _ShapeCollector, layout: CellLayout) -> None:
    lo = np.asarray(layout.table_min_xy)
    hi = np.asarray(layout.table_max_xy)
    thickness = layout.table_thickness
    top = _label(ObjectClass.STATIC, TABLE_C, "table")
    centre = [*((lo + hi) / 2).tolist(), -thickness / 2]
    collector.box(centre, [*((hi - lo) / 2).tolist(), thickness / 2], top)
    leg_height = -layout.floor_z - thickness
    half_leg = layout.leg_size / 2
    for x in (lo[0] + 0.05, hi[0] - 0.05):
        for y in (lo[1] + 0.05, hi[1] - 0.05):
            collector.box(
                (x, y, layout.floor_z + leg_height / 2),
                (half_leg, half_leg, leg_height / 2),
                _label(ObjectClass.STATIC, TABLE_C, "table_leg"),
            )


def _add_parts_boxes(collector: _ShapeCollector, layout: CellLayout) -> None:
    sx, sy, sz = layout.box_size
    wall = layout.box_wall
    for region, (cx, cy) in enumerate(layout.box_centres_xy):
        label = _label(ObjectClass.STATIC, PARTS_BOX_C, f"parts_box_{region}", region)
        collector.box((cx, cy, wall / 2), (sx / 2, sy / 2, wall / 2), label)
        wall_z = wall + (sz - wall) / 2
        wall_half_z = (sz - wall) / 2
        for side in (-1.0, 1.0):
            collector.box(
                (cx + side * (sx - wall) / 2, cy, wall_z), (wall / 2, sy / 2, wall_half_z), label
            )
            collector.box(
                (cx, cy + side * (sy - wall) / 2, wall_z),
                (sx / 2 - wall, wall / 2, wall_half_z),
                label,
            )


def _add_coat_rack(collector: _ShapeCollector, layout: CellLayout) -> None:
    x, y = layout.coat_rack_xy
    floor = layout.floor_z
    height = 1.80
    label = _label(ObjectClass.COAT_RACK, DECOY_C, "coat_rack")
    collector.cylinder((x, y, floor), (x, y, floor + 0.03), 0.25, label)
    collector.cylinder((x, y, floor), (x, y, floor + height), 0.02, label)
    top = floor + height - 0.08
    for angle in np.linspace(0.0, 2.0 * np.pi, 4, endpoint=False):
        tip = (x + 0.12 * np.cos(angle), y + 0.12 * np.sin(angle), top + 0.06)
        collector.cylinder((x, y, top), tip, 0.012, label)
    # A coat hanging from the hook that faces the cell (towards -x), its shoulders at the hook.
    coat = _label(ObjectClass.COAT_RACK, DECOY_C, "coat")
    cx, cy = x - 0.17, y
    collector.capsule((cx, cy, top - 0.22), (cx, cy, top - 0.75), 0.14, coat)
    collector.capsule((cx, cy - 0.18, top - 0.12), (cx, cy + 0.18, top - 0.12), 0.07, coat)
    for side in (-1.0, 1.0):
        collector.capsule(
            (cx, cy + side * 0.20, top - 0.16), (cx, cy + side * 0.18, top - 0.70), 0.05, coat
        )


def build_static_scene(layout: CellLayout | None = None, *, decoys: bool = True) -> StaticScene:
    """Floor, table with legs, six open parts boxes and (with `decoys`) a mannequin and a coat
    rack."""
    layout = layout or default_layout()
    collector = _ShapeCollector(first_id=1, id_limit=STATIC_ID_LIMIT)
    collector.plane(
        (0.0, 0.0, layout.floor_z), (0.0, 0.0, 1.0), _label(ObjectClass.STATIC, FLOOR_C, "floor")
    )
    _add_table(collector, layout)
    _add_parts_boxes(collector, layout)
    if decoys:
        _add_decoys(collector, layout)
    objects = tuple(collector.objects)
    return StaticScene(
        layout, collector.shape_set(), objects, LabelTable.from_objects(objects, layout.ambient_c)
    )


def _add_decoys(collector: _ShapeCollector, layout: CellLayout) -> None:
    mannequin = person_pose(
        (*layout.mannequin_xy, layout.floor_z), yaw=np.pi, height=layout.worker_height
    )
    label = _label(ObjectClass.MANNEQUIN, DECOY_C, "mannequin")
    for a, b, r in zip(mannequin.a, mannequin.b, mannequin.radii, strict=True):
        collector.capsule(a, b, float(r), label)
    _add_coat_rack(collector, layout)


# ---------------------------------------------------------------------------------------------
# People
# ---------------------------------------------------------------------------------------------

# Capsule order of `person_pose`; the materials are those of a worker in a long-sleeved shirt.
PERSON_PARTS = (
    "head",
    "neck",
    "torso",
    "shoulders",
    "pelvis",
    "thigh_l",
    "thigh_r",
    "shin_l",
    "shin_r",
    "upper_arm_l",
    "upper_arm_r",
    "forearm_l",
    "forearm_r",
    "hand_l",
    "hand_r",
)
_SKIN_PARTS = frozenset({"head", "neck", "hand_l", "hand_r"})
_FOREARMS = frozenset({"forearm_l", "forearm_r"})

# Proportions of a person of 1.75 m, as fractions of the height (floor = 0).
_HIP_Z, _KNEE_Z, _ANKLE_Z = 0.526, 0.286, 0.046
_SHOULDER_Z, _NECK_Z, _HEAD_Z = 0.830, 0.880, 0.937
_UPPER_ARM, _FOREARM_TO_HAND = 0.171, 0.200  # shoulder-elbow, elbow-hand centre
_SHOULDER_HALF_WIDTH, _HIP_HALF_WIDTH = 0.107, 0.055


def _arm_joints(
    shoulder: FloatArray, target: FloatArray, outward: FloatArray, upper: float, lower: float
) -> tuple[FloatArray, FloatArray]:
    """Elbow and hand centre of a two-link arm reaching for `target` (clamped to the reach)."""
    offset = target - shoulder
    distance = float(np.linalg.norm(offset))
    direction = offset / distance if distance > 1e-9 else np.array([0.0, 0.0, -1.0])
    reach = np.clip(distance, abs(upper - lower) + 1e-6, upper + lower - 1e-6)
    along = (upper**2 - lower**2 + reach**2) / (2.0 * reach)
    height = np.sqrt(max(upper**2 - along**2, 0.0))
    # Elbows bend down and slightly outwards, as people's do when reaching over a table.
    hint = np.array([0.0, 0.0, -1.0]) + 0.5 * outward
    bend = hint - np.dot(hint, direction) * direction
    if np.linalg.norm(bend) < 1e-9:
        bend = outward - np.dot(outward, direction) * direction
    bend /= np.linalg.norm(bend)
    elbow = shoulder + along * direction + height * bend
    hand = shoulder + reach * direction
    return elbow, hand


def person_pose(
    feet_centre: ArrayLike,
    yaw: float,
    height: float = 1.75,
    lean_rad: float = 0.0,
    left_hand_target: ArrayLike | None = None,
    right_hand_target: ArrayLike | None = None,
) -> Capsules:
    """Capsules of a standing person (order `PERSON_PARTS`), facing `yaw` about z.

    The upper body pivots forward about the hips by `lean_rad`; each hand reaches for its
    target, or hangs in front of the thigh when no target is given. A head is a capsule with
    coincident ends.
    """
    base = np.asarray(feet_centre, dtype=np.float64)
    left = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    hip_centre = base + _HIP_Z * height * up
    # Leaning rotates the upper body about the hip axis (the person's left-right axis).
    lean = rotation_from_rpy(0.0, 0.0, yaw) @ rotation_from_rpy(0.0, lean_rad, 0.0)
    lean_up = lean @ np.array([0.0, 0.0, 1.0])
    lean_forward = lean @ np.array([1.0, 0.0, 0.0])

    def upper_body(z_fraction: float, sideways: float = 0.0) -> FloatArray:
        return hip_centre + (z_fraction - _HIP_Z) * height * lean_up + sideways * height * left

    shoulder_l = upper_body(_SHOULDER_Z, _SHOULDER_HALF_WIDTH)
    shoulder_r = upper_body(_SHOULDER_Z, -_SHOULDER_HALF_WIDTH)
    upper, lower = _UPPER_ARM * height, _FOREARM_TO_HAND * height
    joints = {}
    for side, shoulder, target, sign in (
        ("l", shoulder_l, left_hand_target, 1.0),
        ("r", shoulder_r, right_hand_target, -1.0),
    ):
        rest = shoulder + 0.12 * lean_forward - 0.95 * (upper + lower) * up + sign * 0.03 * left
        aim = rest if target is None else np.asarray(target, dtype=np.float64)
        elbow, hand = _arm_joints(shoulder, aim, sign * left, upper, lower)
        wrist = elbow + (hand - elbow) * (1.0 - 0.045 * height / lower)
        joints[side] = (shoulder, elbow, wrist, hand)

    legs = {}
    for side, sign in (("l", 1.0), ("r", -1.0)):
        sideways = sign * _HIP_HALF_WIDTH * height * left
        legs[side] = tuple(
            base + z_fraction * height * up + sideways for z_fraction in (_HIP_Z, _KNEE_Z, _ANKLE_Z)
        )

    s = height / 1.75  # radii scale with size
    head = upper_body(_HEAD_Z)
    segments = [
        (head, head, 0.10 * s),
        (upper_body(_SHOULDER_Z), upper_body(_NECK_Z), 0.05 * s),
        (upper_body(0.60), upper_body(0.77), 0.14 * s),
        (shoulder_l, shoulder_r, 0.07 * s),
        (legs["l"][0], legs["r"][0], 0.11 * s),
    ]
    # Thighs and shins, then upper arms, forearms and hands: consecutive links of each chain,
    # left before right, in the order of PERSON_PARTS.
    for chains, radii in ((legs, (0.075, 0.055)), (joints, (0.05, 0.04, 0.04))):
        for link, radius in enumerate(radii):
            for side in ("l", "r"):
                segments.append((chains[side][link], chains[side][link + 1], radius * s))
    a, b, r = zip(*segments, strict=True)
    return Capsules(np.array(a), np.array(b), np.array(r))


# ---------------------------------------------------------------------------------------------
# Per-frame bodies
# ---------------------------------------------------------------------------------------------


def _vector(values: ArrayLike, count: int, dtype: type = np.float64) -> NDArray:
    return _readonly(np.broadcast_to(np.asarray(values, dtype=dtype), (count,)), (count,), dtype)


@dataclass(frozen=True, eq=False)
class RobotBody:
    """The robot's bounding spheres in the cell frame, each with a temperature."""

    spheres: Spheres
    temperatures_c: FloatArray
    is_motor: NDArray[np.bool_]

    def __post_init__(self) -> None:
        count = len(self.spheres)
        if count > ROBOT_MAX_SPHERES:
            raise ValueError(f"RobotBody: at most {ROBOT_MAX_SPHERES} spheres")
        object.__setattr__(self, "temperatures_c", _vector(self.temperatures_c, count))
        object.__setattr__(self, "is_motor", _vector(self.is_motor, count, np.bool_))


@dataclass(frozen=True, eq=False)
class WorkerBody:
    """One worker's capsules with per-capsule material and temperature."""

    capsules: Capsules
    materials: NDArray[np.int8]
    temperatures_c: FloatArray

    def __post_init__(self) -> None:
        count = len(self.capsules)
        if count > WORKER_ID_STRIDE:
            raise ValueError(f"WorkerBody: at most {WORKER_ID_STRIDE} capsules")
        object.__setattr__(self, "materials", _vector(self.materials, count, np.int8))
        object.__setattr__(self, "temperatures_c", _vector(self.temperatures_c, count))

    @classmethod
    def from_capsules(
        cls,
        capsules: Capsules,
        sleeves_rolled: bool = False,
        skin_c: float = SKIN_C,
        cloth_c: float = CLOTH_C,
    ) -> WorkerBody:
        """Label `person_pose` capsules: head, neck, hands (and forearms if rolled) are skin."""
        skin = _SKIN_PARTS | _FOREARMS if sleeves_rolled else _SKIN_PARTS
        materials = np.array(
            [Material.SKIN if part in skin else Material.CLOTH for part in PERSON_PARTS],
            dtype=np.int8,
        )
        temperatures = np.where(materials == Material.SKIN, skin_c, cloth_c)
        return cls(capsules, materials, temperatures)


@dataclass(frozen=True, eq=False)
class ToolBody:
    """A handheld or lying tool: capsules and boxes at one temperature."""

    capsules: Capsules = field(default_factory=_no_capsules)
    boxes: OrientedBoxes = field(default_factory=OrientedBoxes.empty)
    temperature_c: float = TOOL_C

    def __post_init__(self) -> None:
        if len(self.capsules) + len(self.boxes) > TOOL_ID_STRIDE:
            raise ValueError(f"ToolBody: at most {TOOL_ID_STRIDE} primitives")


@dataclass(frozen=True, eq=False)
class DynamicScene:
    """Everything that moves in one frame."""

    robot: RobotBody | None = None
    workers: tuple[WorkerBody, ...] = ()
    tools: tuple[ToolBody, ...] = ()

    def __post_init__(self) -> None:
        if len(self.workers) > MAX_WORKERS or len(self.tools) > MAX_TOOLS:
            raise ValueError(f"DynamicScene: at most {MAX_WORKERS} workers, {MAX_TOOLS} tools")

    def shapes(self) -> ShapeSet:
        """The frame's primitives with their fixed-range ids."""
        spheres = self.robot.spheres if self.robot is not None else _no_spheres()
        capsule_parts = [w.capsules for w in self.workers] + [t.capsules for t in self.tools]
        capsule_ids = [
            WORKER_ID_BASE + w * WORKER_ID_STRIDE + np.arange(len(body.capsules))
            for w, body in enumerate(self.workers)
        ] + [
            TOOL_ID_BASE + k * TOOL_ID_STRIDE + np.arange(len(tool.capsules))
            for k, tool in enumerate(self.tools)
        ]
        box_ids = [
            TOOL_ID_BASE + k * TOOL_ID_STRIDE + len(tool.capsules) + np.arange(len(tool.boxes))
            for k, tool in enumerate(self.tools)
        ]
        boxes = [t.boxes for t in self.tools]
        return ShapeSet(
            spheres=spheres,
            sphere_ids=ROBOT_ID_BASE + np.arange(len(spheres)),
            capsules=_concat_capsules(capsule_parts),
            capsule_ids=np.concatenate([_no_ids(), *capsule_ids]),
            boxes=_concat_boxes(boxes),
            box_ids=np.concatenate([_no_ids(), *box_ids]),
        )

    def labels(self, static: LabelTable) -> LabelTable:
        """`static` plus this frame's ids with their classes and temperatures."""
        ids, classes, temperatures, instances = [], [], [], []
        if self.robot is not None:
            count = len(self.robot.spheres)
            ids.append(ROBOT_ID_BASE + np.arange(count))
            classes.append(
                np.where(self.robot.is_motor, ObjectClass.ROBOT_MOTOR, ObjectClass.ROBOT)
            )
            temperatures.append(self.robot.temperatures_c)
            instances.append(np.zeros(count, dtype=np.int16))
        for w, body in enumerate(self.workers):
            count = len(body.capsules)
            ids.append(WORKER_ID_BASE + w * WORKER_ID_STRIDE + np.arange(count))
            classes.append(np.full(count, ObjectClass.WORKER))
            temperatures.append(body.temperatures_c)
            instances.append(np.full(count, w))
        for k, tool in enumerate(self.tools):
            count = len(tool.capsules) + len(tool.boxes)
            ids.append(TOOL_ID_BASE + k * TOOL_ID_STRIDE + np.arange(count))
            classes.append(np.full(count, ObjectClass.TOOL))
            temperatures.append(np.full(count, tool.temperature_c))
            instances.append(np.full(count, k))
        if not ids:
            return static
        return static.with_ids(
            np.concatenate(ids),
            np.concatenate(classes),
            np.concatenate(temperatures),
            np.concatenate(instances),
        )


def _concat_capsules(parts: list[Capsules]) -> Capsules:
    if not parts:
        return _no_capsules()
    return Capsules(
        np.concatenate([p.a for p in parts]),
        np.concatenate([p.b for p in parts]),
        np.concatenate([p.radii for p in parts]),
    )


def _concat_boxes(parts: list[OrientedBoxes]) -> OrientedBoxes:
    if not parts:
        return OrientedBoxes.empty()
    return OrientedBoxes(
        np.concatenate([p.centres for p in parts]),
        np.concatenate([p.half_extents for p in parts]),
        np.concatenate([p.rotations for p in parts]),
    )


def robot_body_from_chain(
    joints: ArrayLike,
    link_radius: ArrayLike,
    spacing: float = 0.08,
    link_c: float = ROBOT_LINK_C,
    motor_c: float = ROBOT_MOTOR_C,
    motor_scale: float = 1.15,
) -> RobotBody:
    """Spheres along a kinematic chain's polyline (K, 3), with a hot motor at each joint.

    Link spheres are spaced at most `spacing` apart so their union covers the link; motors are
    slightly larger than the link so that their warm housings are visible.
    """
    points = np.asarray(joints, dtype=np.float64).reshape(-1, 3)
    radii = np.broadcast_to(np.asarray(link_radius, dtype=np.float64), (len(points) - 1,))
    centres, sphere_radii, motor = [], [], []
    for start, end, radius in zip(points[:-1], points[1:], radii, strict=True):
        steps = max(int(np.ceil(np.linalg.norm(end - start) / spacing)), 1)
        for fraction in (np.arange(1, steps) / steps).tolist():
            centres.append(start + fraction * (end - start))
            sphere_radii.append(radius)
            motor.append(False)
    joint_radii = np.concatenate((radii[:1], np.maximum(radii[:-1], radii[1:]), radii[-1:]))
    centres.extend(points)
    sphere_radii.extend(joint_radii * motor_scale)
    motor.extend([True] * len(points))
    temperatures = np.where(motor, motor_c, link_c)
    return RobotBody(Spheres(np.array(centres), np.array(sphere_radii)), temperatures, motor)


def merge_shapes(*sets: ShapeSet) -> ShapeSet:
    """One shape set holding every primitive of `sets`, in order."""
    return ShapeSet(
        spheres=Spheres(
            np.concatenate([s.spheres.centres for s in sets]),
            np.concatenate([s.spheres.radii for s in sets]),
        ),
        sphere_ids=np.concatenate([s.sphere_ids for s in sets]),
        capsules=_concat_capsules([s.capsules for s in sets]),
        capsule_ids=np.concatenate([s.capsule_ids for s in sets]),
        cylinders=_concat_capsules([s.cylinders for s in sets]),
        cylinder_ids=np.concatenate([s.cylinder_ids for s in sets]),
        boxes=_concat_boxes([s.boxes for s in sets]),
        box_ids=np.concatenate([s.box_ids for s in sets]),
        planes=Planes(
            np.concatenate([s.planes.points for s in sets]).reshape(-1, 3),
            np.concatenate([s.planes.normals for s in sets]).reshape(-1, 3),
        ),
        plane_ids=np.concatenate([s.plane_ids for s in sets]),
    )
