"""The simulated cell at one instant: what every camera sees, and the ground truth.

Pure: takes the time, the worker's motion source and the robot's geometry (its link spheres
as the robot bridge publishes them); returns the camera frames and the truth. No zenoh, no
clock, deterministic for a seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from common.geometry import Capsules, Spheres, capsules_to_spheres_min_distance
from services.workcell_sim import scene
from services.workcell_sim.body import KEYPOINTS, BodyDimensions, BodyPose, body_capsules
from services.workcell_sim.cameras import CameraSpec, default_camera_rig
from services.workcell_sim.render import DepthRenderer, DepthSensor, ThermalSensor
from services.workcell_sim.worker import ReachTruth

MOTOR_RADIUS_M = 0.045
TOOL_PERIOD_S = 16.0


class MotionSource(Protocol):
    """Where the worker is at time t: procedural reaches or replayed motion capture."""

    dims: BodyDimensions

    def pose_at(self, t: float) -> BodyPose | None: ...

    def truth_at(self, t: float) -> ReachTruth: ...


@dataclass(frozen=True)
class RobotGeometry:
    """The robot as the cameras see it: link spheres (N, 4) and joint origins (J, 3)."""

    link_spheres: NDArray[np.float64]
    joint_origins: NDArray[np.float64]


@dataclass(frozen=True)
class Truth:
    worker_present: bool
    keypoints: NDArray[np.float64]
    reaching_region: int
    reaching_hand: str | None
    reach_start_s: float | None
    reach_end_s: float | None
    min_distance_m: float | None
    closest_human_point: NDArray[np.float64]
    closest_robot_point: NDArray[np.float64]


@dataclass(frozen=True)
class FrameSet:
    depth_mm: dict[str, NDArray[np.uint16]]
    temperature_c: dict[str, NDArray[np.float32]]
    truth: Truth


def worker_body(pose: BodyPose, dims: BodyDimensions, floor_z: float) -> tuple[Capsules, list]:
    """The worker's capsules, legs included (standing straight under the hips), and materials."""
    body = body_capsules(pose, dims)
    a, b, radii = list(body.a), list(body.b), list(body.radii)
    materials = list(body.materials)
    hips = body.names.index("hips")
    for hip in (body.a[hips], body.b[hips]):
        knee = np.array([hip[0], hip[1], floor_z + 0.5 * (hip[2] - floor_z)])
        foot = np.array([hip[0], hip[1], floor_z + 0.06])
        for start, end, radius in ((hip, knee, 0.07), (knee, foot, 0.055)):
            a.append(start)
            b.append(end)
            radii.append(radius)
            materials.append("cloth")
    return Capsules(np.array(a), np.array(b), np.array(radii)), materials


def tool_in_hand(pose: BodyPose, hand: str) -> Capsules:
    """A large screwdriver held in `hand`: a handle from the palm out past the fingertips
    and a shaft beyond it, thick enough for the cameras to see at the cell's distances."""
    wrist, centre = pose[f"{hand[0]}_wrist"], pose[f"{hand[0]}_hand"]
    direction = centre - wrist
    direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
    handle_end = centre + 0.15 * direction
    tip = handle_end + 0.15 * direction
    return Capsules(np.array([centre, handle_end]), np.array([handle_end, tip]),
                    np.array([0.02, 0.008]))  # fmt: skip


def tool_on_table(layout: scene.CellLayout) -> Capsules:
    x = layout.table_max_xy[0] - 0.1
    y = layout.table_min_xy[1] + 0.25
    z = 0.02  # the table top is z = 0
    return Capsules(np.array([[x, y, z], [x, y + 0.08, z]]),
                    np.array([[x, y + 0.08, z], [x, y + 0.2, z - 0.01]]),
                    np.array([0.018, 0.004]))  # fmt: skip


def robot_body(robot: RobotGeometry | None) -> scene.RobotBody | None:
    """The robot's link spheres plus a warm motor sphere at every joint origin."""
    if robot is None:
        return None
    links = robot.link_spheres
    centres = np.vstack([links[:, :3], robot.joint_origins])
    radii = np.concatenate([links[:, 3], np.full(len(robot.joint_origins), MOTOR_RADIUS_M)])
    motor = np.r_[np.zeros(len(links), bool), np.ones(len(robot.joint_origins), bool)]
    temperatures = np.where(motor, scene.ROBOT_MOTOR_C, scene.ROBOT_LINK_C)
    return scene.RobotBody(Spheres(centres, radii), temperatures, motor)


class Workcell:
    """Renders the default cell for every camera of the rig."""

    def __init__(
        self,
        motion: MotionSource | None,
        *,
        seed: int,
        rig: tuple[CameraSpec, ...] | None = None,
        layout: scene.CellLayout | None = None,
        decoys: bool = True,
    ) -> None:
        self.rig = rig or default_camera_rig()
        self.layout = layout or scene.default_layout()
        self._static = scene.build_static_scene(self.layout, decoys=decoys)
        self._motion = motion
        self._renderers = {cam.camera_id: DepthRenderer(cam, self._static) for cam in self.rig}
        rng = np.random.default_rng(seed)
        self._depth_sensors = {
            c.camera_id: DepthSensor(c, rng) for c in self.rig if c.kind == "depth"
        }
        self._thermal_sensors = {
            c.camera_id: ThermalSensor(c, rng) for c in self.rig if c.kind == "thermal"
        }
        self._tool_phase = float(rng.uniform(0, TOOL_PERIOD_S))

    def step(self, t_s: float, robot: RobotGeometry | None) -> FrameSet:
        pose = self._motion.pose_at(t_s) if self._motion is not None else None
        dynamic, worker = self._dynamic_scene(t_s, pose, robot)
        shapes = dynamic.shapes()
        labels = dynamic.labels(self._static.labels)
        depth, thermal = {}, {}
        for camera_id, renderer in self._renderers.items():
            depth_m, ids = renderer.render(shapes)
            if camera_id in self._depth_sensors:
                depth[camera_id] = self._depth_sensors[camera_id].measure(depth_m)
            else:
                thermal[camera_id] = self._thermal_sensors[camera_id].measure(
                    ids, labels.temperature_c
                )
        return FrameSet(depth, thermal, self._truth(t_s, pose, worker, robot))

    def _holds_tool(self, t_s: float, pose: BodyPose | None) -> bool:
        return pose is not None and ((t_s + self._tool_phase) % TOOL_PERIOD_S) < TOOL_PERIOD_S / 2

    def _dynamic_scene(
        self, t_s: float, pose: BodyPose | None, robot: RobotGeometry | None
    ) -> tuple[scene.DynamicScene, Capsules | None]:
        workers, worker = (), None
        if pose is not None:
            worker, materials = worker_body(pose, self._motion.dims, self.layout.floor_z)
            material = np.array(
                [scene.Material.SKIN if m == "skin" else scene.Material.CLOTH for m in materials],
                dtype=np.int8,
            )
            temperature = np.where(material == scene.Material.SKIN, scene.SKIN_C, scene.CLOTH_C)
            workers = (scene.WorkerBody(worker, material, temperature),)
        tool, _ = self.tool_at(t_s, pose)
        return scene.DynamicScene(robot_body(robot), workers, (scene.ToolBody(tool),)), worker

    def tool_at(self, t_s: float, pose: BodyPose | None = None) -> tuple[Capsules, bool]:
        """The screwdriver's capsules at t and whether the worker holds it (else it lies on
        the table)."""
        if pose is None and self._motion is not None:
            pose = self._motion.pose_at(t_s)
        if self._holds_tool(t_s, pose):
            return tool_in_hand(pose, self._tool_hand(t_s)), True
        return tool_on_table(self.layout), False

    def _tool_hand(self, t_s: float) -> str:
        reaching = self._motion.truth_at(t_s).hand if self._motion is not None else None
        return "left" if reaching != "left" else "right"

    def _truth(
        self,
        t_s: float,
        pose: BodyPose | None,
        worker: Capsules | None,
        robot: RobotGeometry | None,
    ) -> Truth:
        nan3 = np.full(3, 0.0)
        if pose is None:
            return Truth(False, np.zeros((0, 3)), -1, None, None, None, None, nan3, nan3)
        reach = self._motion.truth_at(t_s)
        distance, human_point, robot_point = None, nan3, nan3
        if robot is not None and worker is not None:
            pair = self._closest_to_robot(t_s, pose, worker, robot)
            distance, human_point, robot_point = (float(pair.distance), pair.point_a, pair.point_b)
        return Truth(
            True, np.asarray(pose), reach.region, reach.hand, reach.start_s, reach.end_s,
            distance, human_point, robot_point,
        )  # fmt: skip

    def _closest_to_robot(self, t_s: float, pose: BodyPose, worker: Capsules, robot: RobotGeometry):
        """The closest pair between the person (their body and the tool in their hand) and
        the robot as rendered (link spheres and motors)."""
        spheres = robot_body(robot).spheres
        pair = capsules_to_spheres_min_distance(worker, spheres)
        tool, held = self.tool_at(t_s, pose)
        if held:
            tool_pair = capsules_to_spheres_min_distance(tool, spheres)
            if tool_pair.distance < pair.distance:
                return tool_pair
        return pair

    def true_distance(self, t_s: float, robot: RobotGeometry) -> float | None:
        """The true human-robot distance at t without rendering (None with nobody in the
        cell): what `step`'s truth gives, for instants between frames."""
        pose = self._motion.pose_at(t_s) if self._motion is not None else None
        if pose is None:
            return None
        worker, _ = worker_body(pose, self._motion.dims, self.layout.floor_z)
        return float(self._closest_to_robot(t_s, pose, worker, robot).distance)


KEYPOINT_NAMES = KEYPOINTS
