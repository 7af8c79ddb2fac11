"""How far the closest-point tracker's approach speed lags a reaching hand, and what that costs S.

A Kalman filter's velocity lags an acceleration: with the constant-velocity model a start
from standing to 1.6 m/s reads 0.20 m/s after one frame. This measures the lag of
`ClosestPointTracker` for each of --trackers (motion model and process noise) on two kinds of
motion, each tracked as the pipeline tracks its closest point, at the cameras' rate:

- recorded: the fingertips of the UE ADL trials (Vicon, 100 Hz, --tasks) with --noise of
  Gaussian position noise. The approach direction is the true motion's (the worst case: the
  hand heading straight for the robot).
- simulated (--episodes N): the perception pipeline's closest point on the simulator's
  procedural reaches, as `tests/unit/test_pipeline.py` takes it: a probe sphere 0.25 m above
  the target box stands in for the robot, and the frames count while the closest point is
  on the reaching hand. The closest point slides over the hand's surface and carries the
  pipeline's noise; the approach direction is towards the probe.

Per frame, the shortfall is the true approach speed minus the one the monitor takes (the
estimate along the approach direction, or the ISO speed while the velocity is not trusted: a
new track). It costs S (T_R + T_S) x alpha x shortfall, printed with alpha = 1; "over" is
the overestimate of a trusted estimate (p99), which costs stop time. The recorded motion
also gives the noise when still: the estimated speed in frames where the fingertip moves
slower than 0.05 m/s (it raises S through v_H and alpha while the worker holds still).

    python benchmarks/bench_tracking_lag.py --ue-adl ../shared/data/ue_adl --episodes 3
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
from services.sensor_fusion.pipeline import PerceptionConfig, PerceptionPipeline
from services.sensor_fusion.tracking import ClosestPointTracker
from services.workcell_sim.body import KEYPOINT_INDEX
from services.workcell_sim.mocap import fill_gaps, list_trials, read_vicon_csv
from services.workcell_sim.motion import EPISODE_S, ProceduralEpisodes
from services.workcell_sim.scene import default_layout
from services.workcell_sim.world import Workcell
from tools.progress import print_progress
from tools.simcell import depth_cameras, pinhole

STILL_SPEED = 0.05  # m/s: below this the fingertip counts as still
SMOOTHING_HZ = 10.0  # the dataset's own low-pass cut-off: above it is marker noise
ON_HAND_M = 0.12  # the closest point this near the hand's centre is on the hand
MODELS = {"velocity": ("constant_velocity", "accel_sigma"),
          "acceleration": ("constant_acceleration", "jerk_sigma")}  # fmt: skip
DEFAULT_TRACKERS = "velocity:3,acceleration:25,acceleration:50,acceleration:100"


@dataclass(frozen=True)
class Track:
    """What a tracker is fed (measured; NaN rows: no closest point, the track restarts) and
    what it is judged against, per frame at the camera rate."""

    times: np.ndarray  # (T,) s
    measured: np.ndarray  # (T, 3) m
    true_velocity: np.ndarray  # (T, 3) m/s
    towards: np.ndarray  # (T, 3) unit approach direction
    judged: np.ndarray  # (T,) bool: frames the shortfall counts on
    still: np.ndarray  # (T,) bool: frames the noise when still counts on
    cluster_ids: np.ndarray  # (T,) int: a new id restarts the track, as in the pipeline


def recorded_tracks(root: Path, rate_hz: float, tasks: str, noise_m: float, moving: float,
                    rng: np.random.Generator) -> list[Track]:  # fmt: skip
    """Each UE ADL trial's reaching fingertip, low-passed, resampled, with noise."""
    out = []
    infos = [info for info in list_trials(root) if info.task in tasks]
    for done, info in enumerate(infos, 1):
        print_progress(done, len(infos), "recorded trials")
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
        source_t = np.arange(len(smooth)) / trial.rate_hz
        times = np.arange(0.0, source_t[-1], 1.0 / rate_hz)
        position = _resample(times, source_t, smooth)
        velocity = _resample(times, source_t, np.gradient(smooth, axis=0) * trial.rate_hz)
        speed = np.linalg.norm(velocity, axis=1)
        towards = velocity / np.maximum(speed, 1e-9)[:, None]
        measured = position + rng.normal(0.0, noise_m, position.shape)
        out.append(Track(times, measured, velocity, towards, speed > moving, speed < STILL_SPEED,
                         np.zeros(len(times), dtype=int)))  # fmt: skip
    return out


def _resample(times: np.ndarray, source_t: np.ndarray, series: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(times, source_t, series[:, c]) for c in range(3)])


def simulated_tracks(episodes: int, rate_hz: float) -> list[Track]:
    """The pipeline's closest point on each reach of `episodes` procedural workers."""
    empty = Workcell(None, seed=11)
    cameras = depth_cameras(empty.rig, [empty.step(i / rate_hz, None) for i in range(15)])
    thermal = pinhole(next(s for s in empty.rig if s.kind == "thermal"))
    boxes = default_layout().box_centres_xy
    out = []
    for episode in range(episodes):
        print_progress(episode + 1, episodes, "simulated workers")
        motion = ProceduralEpisodes(3 + episode)
        cell = Workcell(motion, seed=16 + episode, decoys=False)
        reaches = {motion.truth_at(t) for t in np.arange(0.0, EPISODE_S, 0.1)}
        for reach in sorted(reaches - {motion.truth_at(0)}, key=lambda r: r.start_s):
            probe = np.array([*boxes[reach.region], 0.25])
            pipeline = PerceptionPipeline(PerceptionConfig(), cameras, thermal)
            out.append(_reach_track(cell, motion, pipeline, reach, probe, rate_hz))
    return out


def _reach_track(cell, motion, pipeline, reach, probe, rate_hz: float) -> Track:
    hand = KEYPOINT_INDEX[f"{reach.hand[0]}_hand"]
    dt = 1.0 / rate_hz
    times = np.arange(reach.start_s - 0.3, reach.end_s + 0.6, dt)
    measured = np.full((len(times), 3), np.nan)
    velocity, towards = np.zeros((len(times), 3)), np.zeros((len(times), 3))
    judged = np.zeros(len(times), dtype=bool)
    cluster_ids = np.full(len(times), -1)
    for i, t in enumerate(times):
        frames = cell.step(t, None)
        result = pipeline.process(frames.depth_mm, np.array([[*probe, 0.05]]), np.array([0]), t)
        if result.closest is None:
            continue
        point = np.asarray(result.closest.human_point)
        measured[i], cluster_ids[i] = point, result.closest_cluster_id
        velocity[i] = (np.asarray(motion.pose_at(t + dt / 2))[hand]
                       - np.asarray(motion.pose_at(t - dt / 2))[hand]) / dt  # fmt: skip
        towards[i] = (probe - point) / np.linalg.norm(probe - point)
        judged[i] = np.linalg.norm(point - frames.truth.keypoints[hand]) < ON_HAND_M
    still = np.zeros(len(times), dtype=bool)
    return Track(times, measured, velocity, towards, judged, still, cluster_ids)


def tracker_options(spec: str) -> dict:
    """'velocity:3' (accel_sigma 3 m/s^2) or 'acceleration:50' (jerk_sigma 50 m/s^3)."""
    name, _, value = spec.partition(":")
    if name not in MODELS or not value:
        raise ValueError(f"tracker {spec!r}: velocity:<accel_sigma> or acceleration:<jerk_sigma>")
    model, noise = MODELS[name]
    return {"motion_model": model, noise: float(value)}


def measure(tracks: list[Track], options: dict) -> dict:
    iso_speed = SeparationParameters().human_speed
    trusted_limit = MonitorConfig().max_velocity_sigma
    shortfall, over, still_speed = [], [], []
    for track in tracks:
        tracker = ClosestPointTracker(**options)
        for i, (t, point) in enumerate(zip(track.times, track.measured, strict=True)):
            if np.isnan(point[0]):
                tracker.reset()
                continue
            tracked = tracker.update(point, float(t), int(track.cluster_ids[i]))
            trusted = velocity_sigma(tracked.covariance) <= trusted_limit
            if track.judged[i]:
                taken = float(tracked.velocity @ track.towards[i]) if trusted else iso_speed
                true = float(track.true_velocity[i] @ track.towards[i])
                shortfall.append(max(true, 0.0) - max(taken, 0.0))
                if trusted:
                    over.append(max(taken, 0.0) - max(true, 0.0))
            if track.still[i] and trusted:
                still_speed.append(float(np.linalg.norm(tracked.velocity)))
    shortfall = np.array(shortfall)
    return {
        "frames": len(shortfall),
        "p50": float(np.percentile(shortfall, 50)),
        "p99": float(np.percentile(shortfall, 99)),
        "max": float(shortfall.max()),
        "over_p99": float(np.percentile(over, 99)),
        "still_p50": float(np.percentile(still_speed, 50)) if still_speed else float("nan"),
    }


def report(title: str, tracks: list[Track], trackers: dict[str, dict], horizon_s: float) -> None:
    print(f"\n{title}")
    print(f"{'tracker':>16} {'frames':>7} {'short p50':>10} {'p99':>6} {'max':>6} "
          f"{'S p99 m':>8} {'S max m':>8} {'over p99':>9} {'still p50':>10}")  # fmt: skip
    for spec, options in trackers.items():
        m = measure(tracks, options)
        print(f"{spec:>16} {m['frames']:>7} {m['p50']:>10.3f} {m['p99']:>6.3f} "
              f"{m['max']:>6.3f} {horizon_s * m['p99']:>8.3f} {horizon_s * m['max']:>8.3f} "
              f"{m['over_p99']:>9.3f} {m['still_p50']:>10.3f}")  # fmt: skip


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
                        help="recorded motion: position noise added, m (per axis)")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=3,
                        help="simulated procedural workers (0: none)")  # fmt: skip
    parser.add_argument("--frame-rate", type=float, default=30.0, help="camera rate, Hz")
    parser.add_argument("--moving", type=float, default=0.2,
                        help="recorded motion: speed from which a frame counts, m/s")  # fmt: skip
    parser.add_argument("--seed", type=int, default=1, help="of the noise added")
    args = parser.parse_args(argv)
    try:
        trackers = {spec: tracker_options(spec) for spec in args.trackers.split(",")}
    except ValueError as error:
        parser.error(str(error))
    if not args.ue_adl.is_dir():
        parser.error(f"{args.ue_adl} is not a folder (the UE ADL trials; see README)")
    rng = np.random.default_rng(args.seed)
    recorded = recorded_tracks(args.ue_adl, args.frame_rate, args.tasks, args.noise,
                               args.moving, rng)  # fmt: skip
    if not recorded:
        parser.error(f"no usable trials of tasks {args.tasks} under {args.ue_adl}")
    simulated = simulated_tracks(args.episodes, args.frame_rate) if args.episodes else []
    params = SeparationParameters()
    horizon = params.t_r + params.t_s
    speeds = np.concatenate([np.linalg.norm(t.true_velocity, axis=1) for t in recorded])
    print(
        f"shortfall of the approach speed, m/s; S short by (T_R + T_S = {horizon:.2f} s) x "
        "shortfall at alpha = 1; still p50: speed estimated while the fingertip is still"
    )
    report(f"recorded: {len(recorded)} UE ADL fingertips (tasks {args.tasks}), "
           f"{args.frame_rate:g} Hz, noise {args.noise * 1000:g} mm, speed p99 "
           f"{np.percentile(speeds, 99):.2f} max {speeds.max():.2f} m/s, frames over "
           f"{args.moving:g} m/s", recorded, trackers, horizon)  # fmt: skip
    if simulated:
        report(f"simulated: the pipeline's closest point on {len(simulated)} reaches of "
               f"{args.episodes} procedural workers, frames on the reaching hand",
               simulated, trackers, horizon)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
