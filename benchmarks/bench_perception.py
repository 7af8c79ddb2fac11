"""Benchmark of sensor fusion's per-frame-set work on one core (issue 3 goal: <= 8 ms).

Two depth cameras (kinect 512x424, realsense 640x360) and the thermal camera of the
simulated cell, a worker reaching into the boxes while the robot stands at its initial pose;
the detector is off the critical path (not timed). Prints the mean cost per stage (the
paper's fig. 11 breakdown), the total against the goal, and how the total grows with the
number of foreground points.

    python benchmarks/bench_perception.py --frames 300
"""

from __future__ import annotations

import one_core  # first: numpy on one thread, the repository importable

# isort: split


import argparse

import numpy as np

from common.robot_model import sia5d
from services.sensor_fusion.pipeline import (
    PerceptionConfig,
    PerceptionPipeline,
)
from services.workcell_sim.motion import ProceduralEpisodes
from services.workcell_sim.world import RobotGeometry, Workcell
from tools.simcell import depth_cameras, pinhole

GOAL_MS = 8.0


def build(seed: int):
    model = sia5d()
    q = np.zeros(7)
    centres, radii, links = model.link_spheres(q)
    spheres = np.column_stack([centres, radii])
    geometry = RobotGeometry(spheres, model.link_transforms(q)[1:, :3, 3])
    empty = Workcell(None, seed=seed)
    frames = [empty.step(i / 30, geometry) for i in range(20)]
    cameras = depth_cameras(empty.rig, frames, geometry)
    thermal = pinhole(next(spec for spec in empty.rig if spec.kind == "thermal"))
    return cameras, thermal, geometry, spheres, links


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    one_core.pin()
    cameras, thermal, geometry, spheres, links = build(args.seed)
    cell = Workcell(ProceduralEpisodes(args.seed), seed=args.seed + 1)
    sim_frames = [cell.step(5.0 + i / 30, geometry) for i in range(args.frames)]
    pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal, thermal_viewpoint="kinect")
    stages: dict[str, list[float]] = {}
    totals, counts = [], []
    for i, frames in enumerate(sim_frames):
        result = pipeline.process(frames.depth_mm, spheres, links, 5.0 + i / 30,
                                  frames.temperature_c["thermal"])  # fmt: skip
        for stage, ms in result.stage_ms.items():
            stages.setdefault(stage, []).append(ms)
        totals.append(sum(result.stage_ms.values()))
        counts.append(result.foreground_points)
    totals_a, counts_a = np.array(totals[10:]), np.array(counts[10:])  # after warm-up
    print(f"frame sets: {len(totals_a)} (2 depth cameras + thermal, one core)")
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


if __name__ == "__main__":
    main()
