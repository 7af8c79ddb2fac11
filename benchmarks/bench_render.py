"""Benchmark of the workcell renderer: depth + thermal frame-sets per second on one core.

A frame-set is one frame of every camera of the default rig (kinect and realsense depth with
sensor noise, thermal with noise) of a scene where a worker reaches into the parts boxes
with a screwdriver in hand while the robot sweeps over them. The goal is 60 frame-sets/s.
The same frames are then rendered with the NumPy formulation the compiled kernels of
`services/workcell_sim/raster.py` replace: it prints their ratio and whether every frame
of the two came out bit-identical.

    python benchmarks/bench_render.py --frames 600 --seed 1
"""

from __future__ import annotations

import one_core  # first: numpy on one thread, the repository importable

# isort: split


import argparse
import hashlib
import time

import numpy as np

from common.geometry import Capsules
from services.workcell_sim.cameras import CameraSpec, default_camera_rig
from services.workcell_sim.render import DepthRenderer, DepthSensor, ThermalSensor
from services.workcell_sim.scene import (
    CellLayout,
    DynamicScene,
    RobotBody,
    ToolBody,
    WorkerBody,
    build_static_scene,
    default_layout,
    person_pose,
    robot_body_from_chain,
)

GOAL_FPS = 60.0
FRAME_RATE_HZ = 30.0
REACH_PERIOD_S = 3.0


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def worker_at(layout: CellLayout, t: float) -> tuple[WorkerBody, ToolBody]:
    """A worker reaching into box (cycle index mod 6) and back, holding a screwdriver."""
    cycle, phase = divmod(t / REACH_PERIOD_S, 1.0)
    box_x, box_y = layout.box_centres_xy[int(cycle) % layout.region_count]
    station_x, station_y = layout.worker_station_xy
    rest = np.array([station_x - 0.30, station_y - 0.22, 0.05])
    box = np.array([box_x, box_y, layout.box_size[2] + 0.02])
    # Out in the first half, back in the second.
    reach = _smoothstep(2.0 * phase) if phase < 0.5 else _smoothstep(2.0 - 2.0 * phase)
    hand = rest + reach * (box - rest)
    capsules = person_pose(
        (station_x, station_y, layout.floor_z),
        layout.worker_yaw,
        height=layout.worker_height,
        lean_rad=0.35 * reach,
        right_hand_target=hand,
    )
    worker = WorkerBody.from_capsules(capsules, sleeves_rolled=True)
    return worker, screwdriver_in_hand(capsules)


def screwdriver_in_hand(person: Capsules) -> ToolBody:
    """A screwdriver (handle + shaft) continuing the right forearm beyond the hand."""
    wrist, hand = person.b[12], person.b[14]  # forearm_r end, hand_r end
    direction = (hand - wrist) / np.linalg.norm(hand - wrist)
    handle_end = hand + 0.10 * direction
    tip = handle_end + 0.12 * direction
    return ToolBody(
        Capsules(np.array([hand, handle_end]), np.array([handle_end, tip]), [0.016, 0.004])
    )


def robot_at(t: float) -> RobotBody:
    """A three-axis arm polyline sweeping over the boxes, as about 28 spheres."""
    yaw = 0.5 * np.sin(2 * np.pi * t / 4.0)
    shoulder = 0.6 + 0.25 * np.sin(2 * np.pi * t / 3.0)
    elbow = -1.3 + 0.3 * np.sin(2 * np.pi * t / 2.5)
    heading = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    base_top = np.array([0.0, 0.0, 0.34])
    elbow_pos = base_top + 0.40 * (np.cos(shoulder) * heading + np.sin(shoulder) * up)
    wrist = elbow_pos + 0.38 * (np.cos(shoulder + elbow) * heading + np.sin(shoulder + elbow) * up)
    flange = wrist - 0.12 * up
    joints = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.12], base_top, elbow_pos, wrist, flange])
    return robot_body_from_chain(joints, [0.09, 0.08, 0.065, 0.055, 0.045], spacing=0.05)


def scene_at(layout: CellLayout, t: float) -> DynamicScene:
    worker, tool = worker_at(layout, t)
    return DynamicScene(robot_at(t), (worker,), (tool,))


def _frame_buffers(camera: CameraSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ideal depth, ids and the sensor reading of one camera."""
    shape = camera.intrinsics.shape
    reading = np.empty(shape, dtype=np.uint16 if camera.kind == "depth" else np.float32)
    return np.empty(shape, dtype=np.float32), np.empty(shape, dtype=np.int16), reading


def run(frames: int, seed: int, compiled: bool = True) -> tuple[dict[str, float], list[float], str]:
    """Render `frames` frame-sets: (seconds per stage summed over frames, seconds per set,
    a digest of every reading)."""
    layout = default_layout()
    static = build_static_scene(layout)
    rng = np.random.default_rng(seed)
    rig: tuple[CameraSpec, ...] = default_camera_rig()
    renderers = {c.camera_id: DepthRenderer(c, static, compiled) for c in rig}
    depth_sensors = {c.camera_id: DepthSensor(c, rng, compiled) for c in rig if c.kind == "depth"}
    thermal_sensors = {c.camera_id: ThermalSensor(c, rng) for c in rig if c.kind == "thermal"}
    # Frames are reused between frame-sets, as a publisher that serialises each frame can.
    images = {c.camera_id: _frame_buffers(c) for c in rig}
    totals = {"scene": 0.0, "total": 0.0}
    totals.update({f"{c.camera_id}.render": 0.0 for c in rig})
    totals.update({f"{c.camera_id}.sensor": 0.0 for c in rig})
    per_set: list[float] = []
    digest = hashlib.sha256()
    clock = time.perf_counter
    for frame in range(frames):
        start = clock()
        dynamic = scene_at(layout, frame / FRAME_RATE_HZ)
        shapes = dynamic.shapes()
        labels = dynamic.labels(static.labels)
        mark = clock()
        totals["scene"] += mark - start
        for camera_id, renderer in renderers.items():
            depth, ids, reading = images[camera_id]
            renderer.render(shapes, out=(depth, ids))
            rendered = clock()
            if camera_id in depth_sensors:
                depth_sensors[camera_id].measure(depth, out=reading)
            else:
                thermal_sensors[camera_id].measure(ids, labels.temperature_c, out=reading)
            done = clock()
            totals[f"{camera_id}.render"] += rendered - mark
            totals[f"{camera_id}.sensor"] += done - rendered
            digest.update(reading.tobytes())
            mark = clock()
        totals["total"] += mark - start
        per_set.append(mark - start)
    return totals, per_set, digest.hexdigest()


def report(totals: dict[str, float], per_set: list[float]) -> str:
    frames = len(per_set)
    rate = frames / totals["total"]
    # The median shrugs off other processes' bursts on a shared machine.
    median_rate = 1.0 / float(np.median(per_set))
    p90_ms = 1000.0 * float(np.percentile(per_set, 90))
    lines = [
        f"frame-sets: {frames}, {rate:.1f} frame-sets/s ({1000.0 / rate:.2f} ms each), "
        f"goal {GOAL_FPS:.0f}/s: ratio {rate / GOAL_FPS:.2f}",
        f"  median {median_rate:.1f} frame-sets/s (ratio {median_rate / GOAL_FPS:.2f}), "
        f"p90 {p90_ms:.2f} ms",
        f"  dynamic scene build: {1000.0 * totals['scene'] / frames:.2f} ms",
    ]
    for key in sorted(k for k in totals if k.endswith(".render")):
        camera_id = key.removesuffix(".render")
        render_ms = 1000.0 * totals[key] / frames
        sensor_ms = 1000.0 * totals[f"{camera_id}.sensor"] / frames
        lines.append(
            f"  {camera_id:>10}: {render_ms + sensor_ms:6.2f} ms "
            f"(render {render_ms:.2f}, sensor {sensor_ms:.2f})"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frame-sets to render")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    parser.add_argument("--warmup", type=int, default=10, help="frame-sets rendered untimed")
    args = parser.parse_args(argv)
    if args.frames <= 0:
        parser.error("--frames must be positive")
    core = one_core.pin()
    print(f"pinned to core {core}" if core is not None else "core pinning unavailable")
    run(args.warmup, args.seed)
    totals, per_set, digest = run(args.frames, args.seed)
    print(report(totals, per_set))
    print("the NumPy formulation, on the same frames:")
    run(args.warmup, args.seed, compiled=False)
    totals_numpy, per_set_numpy, digest_numpy = run(args.frames, args.seed, compiled=False)
    print(report(totals_numpy, per_set_numpy))
    identical = "yes" if digest == digest_numpy else "NO"
    speedup = totals_numpy["total"] / totals["total"]
    print(f"compiled kernels against NumPy: {speedup:.2f}x; readings bit-identical: {identical}")
    return 0 if digest == digest_numpy else 1


if __name__ == "__main__":
    raise SystemExit(main())
