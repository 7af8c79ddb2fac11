"""python -m tools.detector: train the person detector, or compare its three variants.

    python -m tools.detector train --variant dt           # weights where the service loads them
    python -m tools.detector report --out out/detector    # D-, T-, DT-CNN on held-out frames

Frames come from the workcell simulator with its decoys (mannequin, coat rack, hot motors,
tools); everything is deterministic for --seed (one CPU thread).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from services.sensor_fusion.detector import save_weights
from tools.detector.data import VARIANT_CHANNELS, generate
from tools.detector.train import NAMES, Metrics, default_weights_path, evaluate, report, train
from tools.progress import print_progress

SHIPPED = "--variant dt --frames 400 --epochs 15 --seed 1 --eval-frames 150"


def _common(parser: argparse.ArgumentParser, frames: int, eval_frames: int) -> None:
    parser.add_argument("--frames", type=int, default=frames, help="training frames")
    parser.add_argument("--eval-frames", type=int, default=eval_frames, help="held-out frames")
    parser.add_argument("--epochs", type=int, default=8, help="passes over the training frames")
    parser.add_argument("--seed", type=int, default=1, help="seeds frames, init and shuffles")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m tools.detector",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"The shipped weights (services/sensor_fusion/weights/dt_cnn.pt): train {SHIPPED}",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    one = commands.add_parser("train", help="train one variant and write its weights")
    one.add_argument(
        "--variant", choices=sorted(VARIANT_CHANNELS), default="dt",
        help="dt: fused thermal + depth (RGB-MA), d: depth only, t: thermal only",
    )  # fmt: skip
    one.add_argument(
        "--out", type=Path, default=None,
        help="weights file (default: the service's weights/{variant}_cnn.pt)",
    )  # fmt: skip
    _common(one, frames=300, eval_frames=100)
    compare = commands.add_parser("report", help="train and compare D-, T- and DT-CNN")
    compare.add_argument("--out", type=Path, default=Path("out/detector"),
                         help="folder for detector_report.{md,json,png}")  # fmt: skip
    _common(compare, frames=300, eval_frames=100)
    return parser


def _print_metrics(label: str, m: Metrics) -> None:
    print(f"{label}: mAP {m.map50:.2f} %  FP {m.false_positive:.2f} %  "
          f"FN {m.false_negative:.2f} %  ({m.frames} frames, {m.persons} persons)")  # fmt: skip


def _train_one(args: argparse.Namespace) -> int:
    out = args.out or default_weights_path(args.variant)
    start = time.perf_counter()
    data = generate(args.frames, args.seed, lambda d, t: print_progress(d, t, "train frames"))
    generated = time.perf_counter()
    model, losses = train(data, args.variant, epochs=args.epochs, seed=args.seed)
    trained = time.perf_counter()
    save_weights(model, out)
    print(f"variant      : {NAMES[args.variant]}")
    print(f"frames       : {len(data)} ({data.boxes.count(None)} without a visible worker)")
    print(f"data / train : {generated - start:.1f} s / {trained - generated:.1f} s")
    print(f"loss         : {losses[0]:.3f} -> {np.mean(losses[-5:]):.3f}")
    print(f"weights      : {out} ({out.stat().st_size / 1e6:.2f} MB)")
    if args.eval_frames > 0:
        held_out = generate(
            args.eval_frames, args.seed + 1000, lambda d, t: print_progress(d, t, "eval frames")
        )
        _print_metrics("held-out    ", evaluate(model, held_out, args.variant))
    return 0


def _report(args: argparse.Namespace) -> int:
    if args.eval_frames <= 0:
        print("report: --eval-frames must be positive", file=sys.stderr)
        return 2
    results = report(args.out, frames=args.frames, eval_frames=args.eval_frames,
                     epochs=args.epochs, seed=args.seed)  # fmt: skip
    for variant, m in results.items():
        _print_metrics(NAMES[variant], m)
    print(f"report: {args.out / 'detector_report.md'} (and .json, .png)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.frames <= 0:
        print(f"{args.command}: --frames must be positive", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    return _train_one(args) if args.command == "train" else _report(args)


if __name__ == "__main__":
    raise SystemExit(main())
