"""How far the closest-point tracker's speed lags real reaches, and what that costs S.

A Kalman filter's velocity lags an acceleration: with the constant-velocity model a synthetic
step to 1.6 m/s reads 0.18 m/s after one frame. This measures the lag of `ClosestPointTracker`
on recorded human motion instead, for each of --trackers (motion model and process noise): the
fingertips of the UE ADL trials (Vicon, 100 Hz, --tasks), sampled at the cameras' rate with
--noise Gaussian position noise, tracked as the pipeline tracks its closest point. Per frame in
which the fingertip moves faster than --moving m/s, the speed shortfall is the true speed
minus the estimate's component along the true motion (the worst case: the hand heading
straight for the robot); frames on which the monitor takes the ISO speed (velocity sigma above
its limit, a new track) count that speed as the estimate. The shortfall costs S
(T_R + T_S) x alpha x shortfall, printed with alpha = 1. The price of a fast filter is noise:
the estimated speed in frames where the fingertip moves slower than 0.05 m/s (it raises S
through v_H and alpha while the worker holds still).

    python benchmarks/bench_tracking_lag.py --ue-adl ../shared/data/ue_adl
    python benchmarks/bench_tracking_lag.py --tasks F,A --trackers velocity:3,acceleration:50
"""

from __future__ import annotations

import one_core  # noqa: F401  (first: numpy on one thread, the repository importable)

# isort: split

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import butter, filtfilt

from services.safety_fis.monitor import MonitorConfig, velocity_sigma
from services.safety_fis.separation import SeparationParameters
from services.sensor_fusion.tracking import ClosestPointTracker
from services.workcell_sim.mocap import fill_gaps, list_trials, read_vicon_csv

STILL_SPEED = 0.05  # m/s: below this the fingertip counts as still
SMOOTHING_HZ = 10.0  # the dataset's own low-pass cut-off: above it is marker noise
MODELS = {"velocity": ("constant_velocity", "accel_sigma"),
          "acceleration": ("constant_acceleration", "jerk_sigma")}  # fmt: skip
DEFAULT_TRACKERS = "velocity:3,acceleration:25,acceleration:50,acceleration:100"


@dataclass(frozen=True)
class Trajectory:
    times: np.ndarray  # (T,) s, at the camera rate
    position: np.ndarray  # (T, 3) m, true
    velocity: np.ndarray  # (T, 3) m/s, true


def fingertip_trajectories(root: Path, frame_rate_hz: float, tasks: str) -> list[Trajectory]:
    """Each trial's reaching fingertip, low-passed, resampled at the camera rate."""
    out = []
    for info in list_trials(root):
        if info.task not in tasks:
            continue
        trial, _ = fill_gaps(read_vicon_csv(info.path))
        tip = trial.marker(f"{info.side}FTP")
        known = np.flatnonzero(~np.isnan(tip[:, 0]))
        if len(known) < 30:
            continue
        tip = tip[known[0] : known[-1] + 1]
        if np.isnan(tip).any():  # a gap too long to fill: the trial is left out, not bridged
            continue
        b, a = butter(4, SMOOTHING_HZ / (trial.rate_hz / 2))
        smooth = filtfilt(b, a, tip, axis=0)
        velocity = np.gradient(smooth, axis=0) * trial.rate_hz
        source_t = np.arange(len(smooth)) / trial.rate_hz
        times = np.arange(0.0, source_t[-1], 1.0 / frame_rate_hz)
        out.append(Trajectory(times, _resample(times, source_t, smooth),
                              _resample(times, source_t, velocity)))  # fmt: skip
    return out


def _resample(times: np.ndarray, source_t: np.ndarray, series: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(times, source_t, series[:, c]) for c in range(3)])


def tracker_options(spec: str) -> dict:
    """'velocity:3' (accel_sigma 3 m/s^2) or 'acceleration:50' (jerk_sigma 50 m/s^3)."""
    name, _, value = spec.partition(":")
    if name not in MODELS or not value:
        raise ValueError(f"tracker {spec!r}: velocity:<accel_sigma> or acceleration:<jerk_sigma>")
    model, noise = MODELS[name]
    return {"motion_model": model, noise: float(value)}


def track(trajectory: Trajectory, options: dict, noise_m: float, rng):
    """The tracker's velocity per frame, and whether the monitor trusts it (else S takes the
    ISO speed)."""
    tracker = ClosestPointTracker(**options)
    measured = trajectory.position + rng.normal(0.0, noise_m, trajectory.position.shape)
    used, trusted = np.zeros((len(measured), 3)), np.zeros(len(measured), dtype=bool)
    for i, (t, z) in enumerate(zip(trajectory.times, measured, strict=True)):
        tracked = tracker.update(z, float(t), cluster_id=0)
        trusted[i] = velocity_sigma(tracked.covariance) <= MonitorConfig().max_velocity_sigma
        used[i] = tracked.velocity
    return used, trusted


def measure(trajectories, options: dict, noise_m: float, moving: float, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    iso_speed = SeparationParameters().human_speed
    shortfall, still_speed, trusted_frames, frames = [], [], 0, 0
    for trajectory in trajectories:
        estimate, trusted = track(trajectory, options, noise_m, rng)
        speed = np.linalg.norm(trajectory.velocity, axis=1)
        fast = speed > moving
        heading = trajectory.velocity[fast] / speed[fast, None]
        along = np.where(trusted[fast], np.einsum("ij,ij->i", estimate[fast], heading), iso_speed)
        shortfall.append(speed[fast] - along)
        still_speed.append(np.linalg.norm(estimate[trusted & (speed < STILL_SPEED)], axis=1))
        trusted_frames += int(trusted.sum())
        frames += len(trusted)
    shortfall, still_speed = np.concatenate(shortfall), np.concatenate(still_speed)
    return {
        "moving": len(shortfall),
        "p50": float(np.percentile(shortfall, 50)),
        "p99": float(np.percentile(shortfall, 99)),
        "max": float(shortfall.max()),
        "still_p50": float(np.percentile(still_speed, 50)),
        "still_p99": float(np.percentile(still_speed, 99)),
        "iso_share": 1.0 - trusted_frames / frames,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )  # fmt: skip
    parser.add_argument("--ue-adl", type=Path, default=Path("../shared/data/ue_adl"),
                        help="folder of the UE ADL trials (CSV)")  # fmt: skip
    parser.add_argument("--trackers", default=DEFAULT_TRACKERS,
                        help="motion model:process noise, comma-separated (velocity:<accel_sigma "
                             "m/s^2>, acceleration:<jerk_sigma m/s^3>)")  # fmt: skip
    parser.add_argument("--tasks", default="FADC",
                        help="UE ADL tasks (F forward, A across, D drink, C comb)")  # fmt: skip
    parser.add_argument("--noise", type=float, default=0.01,
                        help="closest-point position noise, m (per axis)")  # fmt: skip
    parser.add_argument("--frame-rate", type=float, default=30.0, help="camera rate, Hz")
    parser.add_argument("--moving", type=float, default=0.2,
                        help="fingertip speed from which a frame is moving, m/s")  # fmt: skip
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    try:
        trackers = {spec: tracker_options(spec) for spec in args.trackers.split(",")}
    except ValueError as error:
        parser.error(str(error))
    if not args.ue_adl.is_dir():
        parser.error(f"{args.ue_adl} is not a folder (the UE ADL trials; see README)")
    trajectories = fingertip_trajectories(args.ue_adl, args.frame_rate, args.tasks)
    if not trajectories:
        parser.error(f"no usable trials of tasks {args.tasks} under {args.ue_adl}")
    speeds = np.concatenate([np.linalg.norm(t.velocity, axis=1) for t in trajectories])
    accels = np.concatenate([np.linalg.norm(np.gradient(t.velocity, t.times, axis=0), axis=1)
                             for t in trajectories])  # fmt: skip
    params = SeparationParameters()
    horizon = params.t_r + params.t_s
    print(f"{len(trajectories)} fingertip trajectories (tasks {args.tasks}) at "
          f"{args.frame_rate:g} Hz, noise {args.noise * 1000:g} mm; speed p99 "
          f"{np.percentile(speeds, 99):.2f} max {speeds.max():.2f} m/s, acceleration p99 "
          f"{np.percentile(accels, 99):.1f} max {accels.max():.1f} m/s^2")  # fmt: skip
    print(f"speed shortfall in m/s over moving frames (> {args.moving:g} m/s); S shortfall = "
          f"(T_R + T_S = {horizon:.2f} s) x speed shortfall, alpha = 1")  # fmt: skip
    print(f"{'tracker':>16} {'moving':>7} {'short p50':>10} {'p99':>6} {'max':>6} "
          f"{'S p99 m':>8} {'S max m':>8} {'still p50':>10} {'p99':>6} {'ISO':>6}")  # fmt: skip
    for spec, options in trackers.items():
        m = measure(trajectories, options, args.noise, args.moving, args.seed)
        print(f"{spec:>16} {m['moving']:>7} {m['p50']:>10.3f} {m['p99']:>6.3f} "
              f"{m['max']:>6.3f} {horizon * m['p99']:>8.3f} {horizon * m['max']:>8.3f} "
              f"{m['still_p50']:>10.3f} {m['still_p99']:>6.3f} {m['iso_share']:>6.1%}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
