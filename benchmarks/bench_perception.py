"""Benchmark of sensor fusion's per-frame-set work on one core (issue 3 goal: <= 8 ms).

Two depth cameras (kinect 512x424, realsense 640x360) and the thermal camera of the
simulated cell, a worker reaching into the boxes, in three cases:

- still: the robot standing at its initial pose, where the backgrounds were fitted;
- fresh: the robot on its task, the backgrounds fitted with it at the task's start (as
  sensor fusion fits them on start-up): what it uncovers is foreground until learned, and
  nothing is learned near the worker, so the learning stage works every frame set, as in
  the realtime cell of `bench_latency.py`;
- commissioned: the robot on its task, the backgrounds those of a commissioned cell (what
  the robot hid at the fit learned as it ran with nobody there), as the closed-loop
  scenarios have them.

The detector is off the critical path (not timed). Prints, per case, the mean cost per
stage (the paper's fig. 11 breakdown, and the learning of what the robot uncovered), the
total (the wall time of the whole call) against the goal, and how the total grows with the
number of foreground points.

    python benchmarks/bench_perception.py --frames 300
"""

from __future__ import annotations

import one_core  # first: numpy on one thread, the repository importable

# isort: split


import argparse
import time

import numpy as np

from common.robot_model import sia5d
from services.robot_bridge.trajectory import default_sia5d_task
from services.sensor_fusion.pipeline import (
    PerceptionConfig,
    PerceptionPipeline,
)
from services.workcell_sim.motion import ProceduralEpisodes
from services.workcell_sim.world import RobotGeometry, Workcell
from tools.progress import print_progress
from tools.simcell import commissioned_cameras, depth_cameras, pinhole, robot_geometry

GOAL_MS = 8.0


def fitted_cameras(seed: int, robot: RobotGeometry):
    """Cameras with backgrounds fitted on the empty cell, the robot at `robot`."""
    empty = Workcell(None, seed=seed)
    frames = [empty.step(i / 30, robot) for i in range(20)]
    return depth_cameras(empty.rig, frames, robot)


CASES = {
    "still": "standing still where the backgrounds were fitted",
    "fresh": "on its task, backgrounds fitted at its start",
    "commissioned": "on its task, backgrounds commissioned (the scenarios', whatever --seed)",
}


def measure(seed: int, n_frames: int, case: str) -> None:
    """Run the pipeline over `n_frames` frame sets of a worker's reaches; print the costs."""
    model = sia5d()
    task = default_sia5d_task(model)

    def pose(t: float) -> np.ndarray:
        return np.zeros(7) if case == "still" else task.evaluate(t)[0]

    if case == "commissioned":
        cameras = commissioned_cameras()
    else:
        cameras = fitted_cameras(seed, robot_geometry(model, pose(0.0)))
    cell = Workcell(ProceduralEpisodes(seed), seed=seed + 1)
    thermal = pinhole(next(spec for spec in cell.rig if spec.kind == "thermal"))
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal, thermal_viewpoint="kinect")
    stages: dict[str, list[float]] = {}
    totals, counts = [], []
    label = f"robot {case}"
    for i in range(n_frames):
        print_progress(i + 1, n_frames, label)
        t = 5.0 + i / 30
        q = pose(t)
        centres, radii, links = model.link_spheres(q)
        frames = cell.step(t, robot_geometry(model, q))
        started = time.perf_counter()
        result = pipeline.process(frames.depth_mm, np.column_stack([centres, radii]), links, t,
                                  frames.temperature_c["thermal"])  # fmt: skip
        totals.append((time.perf_counter() - started) * 1e3)
        for stage, ms in result.stage_ms.items():
            stages.setdefault(stage, []).append(ms)
        counts.append(result.foreground_points)
    totals_a, counts_a = np.array(totals[10:]), np.array(counts[10:])  # after warm-up
    print(f"robot {CASES[case]}: {len(totals_a)} frame sets (2 depth cameras + thermal, one core)")
    for stage, values in stages.items():
        print(f"  {stage:<12} {np.mean(values[10:]):6.2f} ms")
    mean, p99 = totals_a.mean(), np.percentile(totals_a, 99)
    print(f"total: mean {mean:.2f} ms, p50 {np.median(totals_a):.2f}, p99 {p99:.2f} ms")
    for label, value in (("mean", mean), ("p99", p99)):
        print(f"goal {GOAL_MS} ms ({label}): ratio {GOAL_MS / value:.2f} "
              f"({'met' if value <= GOAL_MS else 'NOT met'})")  # fmt: skip
    if counts_a.max() > counts_a.min():
        slope, intercept = np.polyfit(counts_a, totals_a, 1)
        print(f"growth: {intercept:.2f} ms + {slope * 1000:.3f} ms per 1000 foreground points "
              f"(foreground points {counts_a.min()}..{counts_a.max()})")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )  # fmt: skip
    parser.add_argument("--frames", type=int, default=300, help="frame sets per case")
    parser.add_argument("--seed", type=int, default=1, help="the worker's episodes and cell")
    args = parser.parse_args()
    one_core.pin()
    for case in CASES:
        measure(args.seed, args.frames, case)


if __name__ == "__main__":
    main()
