"""python -m tools.calibration: calibrate the cell's cameras on simulator frames.

    python -m tools.calibration depth-robot --camera kinect     # a sphere on the robot's TCP
    python -m tools.calibration depth-thermal                   # a board of heated spheres

Each run renders the frames in the simulated cell (the robot in view, sensor noise on),
starts from a rough camera pose (the true one moved by --guess-m and turned by --guess-deg,
like a nominal mounting), solves the pose as the procedures of Costanzo et al. do, and
compares it with the simulator's ground truth. It prints the figures and writes
{out}/{procedure}_{camera}.json (the solved pose, errors, settings) and a PNG plot.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tools.calibration.procedures import (
    PAPER_ERROR_M,
    DepthRobotResult,
    DepthThermalResult,
    Guess,
    calibrate_depth_to_robot,
    calibrate_depth_to_thermal,
)
from tools.progress import print_progress


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m tools.calibration",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True)
    robot = commands.add_parser("depth-robot", help="depth camera to robot (sphere on the TCP)")
    robot.add_argument("--camera", choices=("kinect", "realsense"), default="kinect")
    robot.add_argument("--poses", type=int, default=12, help="robot poses to teach")
    robot.add_argument("--radius", type=float, default=0.06, help="sphere radius, m")
    robot.add_argument("--offset", type=float, default=0.12,
                       help="sphere centre beyond the TCP along the tool axis, m")  # fmt: skip
    thermal = commands.add_parser("depth-thermal", help="depth camera to thermal camera")
    thermal.add_argument("--camera", choices=("kinect", "realsense"), default="kinect",
                         help="the depth camera the thermal camera is calibrated to")  # fmt: skip
    thermal.add_argument("--placements", type=int, default=6, help="board placements")
    thermal.add_argument("--radius", type=float, default=0.04, help="sphere radius, m")
    thermal.add_argument("--sphere-c", type=float, default=60.0, help="sphere temperature")
    for sub in (robot, thermal):
        sub.add_argument("--guess-m", type=float, default=0.05,
                         help="error of the starting pose, m")  # fmt: skip
        sub.add_argument("--guess-deg", type=float, default=3.0,
                         help="error of the starting pose, degrees")  # fmt: skip
        sub.add_argument("--seed", type=int, default=1)
        sub.add_argument("--out", type=Path, default=Path("out/calibration"))
    return parser


def _pose(matrix: np.ndarray) -> list[list[float]]:
    return [[round(float(v), 6) for v in row] for row in matrix]


def _depth_robot(args: argparse.Namespace) -> dict:
    result: DepthRobotResult = calibrate_depth_to_robot(
        args.camera, poses=args.poses, radius_m=args.radius, offset_m=args.offset,
        guess=Guess(args.guess_m, args.guess_deg), seed=args.seed,
        progress=lambda d, t: print_progress(d, t, "poses"),
    )  # fmt: skip
    c = result.calibration
    translation, rotation = result.error_vs_truth
    print(f"camera            : {result.camera_id}")
    print(f"poses used        : {len(c.errors_m)} of {result.poses}")
    paper_mm = PAPER_ERROR_M[args.camera] * 1e3
    print(f"positioning error : mean {c.mean_error_m * 1e3:.1f} mm, "
          f"max {c.errors_m.max() * 1e3:.1f} mm (paper: {paper_mm:.0f} mm)")  # fmt: skip
    print(f"vs ground truth   : {translation * 1e3:.1f} mm, {rotation:.2f} deg")
    _plot_depth_robot(result, args.out / f"depth_robot_{args.camera}.png")
    return {
        "procedure": "depth_robot", "camera": result.camera_id, "poses": result.poses,
        "poses_used": len(c.errors_m), "mean_error_m": c.mean_error_m,
        "max_error_m": float(c.errors_m.max()), "paper_mean_error_m": PAPER_ERROR_M[args.camera],
        "translation_error_vs_truth_m": translation, "rotation_error_vs_truth_deg": rotation,
        "pose_cell_from_camera": _pose(c.pose_cell_from_camera),
        "truth_pose_cell_from_camera": _pose(result.truth_pose),
        "settings": {"radius_m": args.radius, "offset_m": args.offset, "guess_m": args.guess_m,
                     "guess_deg": args.guess_deg, "seed": args.seed},
    }  # fmt: skip


def _depth_thermal(args: argparse.Namespace) -> dict:
    result: DepthThermalResult = calibrate_depth_to_thermal(
        args.camera, placements=args.placements, radius_m=args.radius, sphere_c=args.sphere_c,
        guess=Guess(args.guess_m, args.guess_deg), seed=args.seed,
        progress=lambda d, t: print_progress(d, t, "placements"),
    )  # fmt: skip
    c = result.calibration
    translation, rotation = result.error_vs_truth
    print(f"depth camera       : {result.depth_camera_id}")
    print(f"sphere pairs       : {len(c.errors_px)} from {result.placements} placements")
    print(f"reprojection error : mean {c.mean_error_px:.2f} px, max {c.errors_px.max():.2f} px")
    print(f"vs ground truth    : {translation * 1e3:.1f} mm, {rotation:.2f} deg")
    _plot_depth_thermal(result, args.out / f"depth_thermal_{args.camera}.png")
    return {
        "procedure": "depth_thermal", "camera": result.depth_camera_id,
        "placements": result.placements, "pairs": len(c.errors_px),
        "mean_reprojection_error_px": c.mean_error_px,
        "max_reprojection_error_px": float(c.errors_px.max()),
        "translation_error_vs_truth_m": translation, "rotation_error_vs_truth_deg": rotation,
        "pose_depth_from_thermal": _pose(c.pose_depth_from_thermal),
        "truth_pose_depth_from_thermal": _pose(result.truth_pose),
        "settings": {"radius_m": args.radius, "sphere_c": args.sphere_c,
                     "guess_m": args.guess_m, "guess_deg": args.guess_deg, "seed": args.seed},
    }  # fmt: skip


def _plot_depth_robot(result: DepthRobotResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errors = result.calibration.errors_m * 1e3
    figure, axis = plt.subplots(figsize=(6, 3.2))
    axis.bar(np.arange(len(errors)), errors, color="tab:blue", label="this calibration")
    axis.axhline(errors.mean(), color="tab:blue", linestyle="--", label="mean")
    paper = PAPER_ERROR_M[result.camera_id] * 1e3
    axis.axhline(paper, color="tab:red", linestyle=":", label="paper mean")
    axis.set_xlabel("robot pose")
    axis.set_ylabel("positioning error, mm")
    axis.set_title(f"{result.camera_id} to robot: sphere centre vs TCP")
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _plot_depth_thermal(result: DepthThermalResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 4.6))
    shown = axis.imshow(result.example_image, cmap="inferno", vmin=20, vmax=65)
    figure.colorbar(shown, ax=axis, label="deg C")
    axis.plot(*result.example_pixels.T, "c+", markersize=12, label="hot spots (thermal)")
    axis.plot(*result.example_reprojected.T, "wo", fillstyle="none", markersize=9,
              label="depth sphere centres, reprojected")  # fmt: skip
    error_px = result.calibration.mean_error_px
    axis.set_title(f"{result.depth_camera_id} to thermal: {error_px:.2f} px mean reprojection")
    axis.legend(fontsize=7, loc="lower right")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    count = args.poses if args.command == "depth-robot" else args.placements
    if count < 2 or args.radius <= 0:
        print(f"{args.command}: need at least 2 poses/placements and a positive radius",
              file=sys.stderr)  # fmt: skip
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        summary = _depth_robot(args) if args.command == "depth-robot" else _depth_thermal(args)
    except (ValueError, RuntimeError) as error:
        print(f"{args.command}: calibration failed: {error}", file=sys.stderr)
        return 1
    name = f"{summary['procedure']}_{summary['camera']}.json"
    (args.out / name).write_text(json.dumps(summary, indent=2) + "\n")
    print(f"written           : {args.out / name} (and .png)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
