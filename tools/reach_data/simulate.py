"""Reach recordings made in the simulator, through the whole perception pipeline.

Consumes a motion source (the procedural worker reaching into the six boxes, or one UE ADL
motion-capture trial replayed at the station); produces a `Recording` as the predictor
would record it from the bus: every frame rendered by the simulated cameras (robot working),
the worker's points found by the sensor-fusion pipeline (background subtraction, robot
filter, clusters; every cluster not ruled out as a person) and thinned as its messages are,
the capture stamps, and the start marks the worker would give. (The person detector does
not run: no cluster is ruled out.) The simulator's truth (the reach's end, the hand) rides
along for evaluation, and places the UE ADL target boxes below; the features never see it.

UE ADL: a trial is placed with its resting hands at the station, as recorded (no shift
towards a box, which would tell the target away by where the body stands); the four reach
targets (forward and across, each hand) are four regions of their own: a 10 x 10 x 20 cm box
around where the trial's hand point settles at the end of the reach (the simulator's truth
places it, as a parts bin would be where the hand goes), so the hand enters it only as it
arrives; drinking and combing are motions to no region (-1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.robot_model import sia5d
from services.predictor.labelling import NO_REGION, LabelConfig, hand_points
from services.predictor.recording import ReachMark, Recording, RecordingBuilder, RegionVolumes
from services.robot_bridge.trajectory import default_sia5d_task
from services.sensor_fusion.pipeline import PerceptionConfig, PerceptionPipeline, person_points
from services.workcell_sim.body import KEYPOINT_INDEX
from services.workcell_sim.mocap import MocapReplay, parse_trial_name, read_vicon_csv
from services.workcell_sim.worker import IdleMotion, Worker
from services.workcell_sim.world import MotionSource, Workcell
from tools.simcell import commissioned_cameras, pinhole, robot_at

FRAME_RATE_HZ = 30.0
BACKGROUND_FRAMES = 12
# UE ADL targets as regions: label per (task, side), and the box around a trial's target.
UE_ADL_REGIONS = {("F", "L"): 0, ("F", "R"): 1, ("A", "L"): 2, ("A", "R"): 3}
MIRRORED_SIDE = {"L": "R", "R": "L"}
TARGET_HALF_SIZE_M = (0.05, 0.05, 0.10)
SETTLED_WINDOW_S = 0.07  # frames this close to the reach's end place its target box

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class Episode:
    """What to record: a motion source, its marks and regions, and how long."""

    motion: MotionSource
    duration_s: float
    marks: tuple[ReachMark, ...]
    hands: dict[float, str]  # mark start -> the hand that moves, for the truth hand point
    regions: RegionVolumes | None = None
    meta: dict | None = None


class SimulatedRecorder:
    """The cell, the robot on its task and the perception pipeline, ready to record."""

    def __init__(self, seed: int = 0, frame_rate_hz: float = FRAME_RATE_HZ) -> None:
        self.seed = seed
        self.frame_rate_hz = frame_rate_hz
        self.model = sia5d()
        self.task = default_sia5d_task(self.model)
        # A commissioned cell's backgrounds, as the closed-loop scenarios have them.
        self._cameras = commissioned_cameras(0, BACKGROUND_FRAMES, frame_rate_hz)
        rig = Workcell(None, seed=seed + 1, decoys=False).rig
        self._thermal = pinhole(next(s for s in rig if s.kind == "thermal"))

    def record(self, episode: Episode, progress: Progress | None = None) -> Recording:
        pipeline = PerceptionPipeline(PerceptionConfig(), self._cameras, self._thermal,
                                      thermal_viewpoint="kinect")  # fmt: skip
        cell = Workcell(episode.motion, seed=self.seed, decoys=False)
        builder = RecordingBuilder(episode.regions, episode.meta)
        for mark in episode.marks:
            builder.add_mark(mark)
        n = int(episode.duration_s * self.frame_rate_hz)
        stage_ms: dict[str, float] = {}
        for i in range(n):
            t = i / self.frame_rate_hz
            q, _ = self.task.evaluate(t)
            centres, radii, links = self.model.link_spheres(q)
            frames = cell.step(t, robot_at(self.model, self.task, t))
            perception = pipeline.process(
                frames.depth_mm,
                np.column_stack([centres, radii]),
                links,
                t,
                frames.temperature_c["thermal"],
            )
            points = person_points(perception.clusters)
            builder.add_frame(t, points, _truth_hand(frames.truth.keypoints, episode, t))
            for stage, ms in perception.stage_ms.items():
                stage_ms[stage] = stage_ms.get(stage, 0.0) + ms / n
            if progress is not None:
                progress(i + 1, n)
        builder.meta["perception_stage_ms"] = stage_ms
        return builder.build()


def _truth_hand(keypoints: np.ndarray, episode: Episode, t: float) -> np.ndarray | None:
    """The hand of the latest mark, while the worker is in view."""
    started = [s for s in episode.hands if s <= t]
    if not started or len(keypoints) == 0:
        return None
    hand = episode.hands[max(started)]
    return keypoints[KEYPOINT_INDEX[f"{hand[0]}_hand"]]


def procedural_episode(seed: int, duration_s: float = 40.0) -> Episode:
    """A procedural worker: walks in, reaches into the six boxes and moves idly, walks out.

    Marks: every reach (its box), and every idle movement as a motion to no region."""
    worker = Worker.from_seed(seed, duration_s)
    marks = [ReachMark(r.start_s, r.region, r.end_s) for r in worker.reaches]
    hands = {r.start_s: r.hand for r in worker.reaches}
    for event in worker.script.events:
        if isinstance(event, IdleMotion):
            marks.append(ReachMark(event.start_s, NO_REGION, event.start_s + event.rise_s))
            hands[event.start_s] = event.hand
    meta = {"source": "procedural", "seed": seed, "duration_s": duration_s}
    return Episode(
        worker, duration_s, tuple(sorted(marks, key=lambda m: m.start_s)), hands, None, meta
    )


def ue_adl_episode(
    path: str | Path, *, mirrored: bool = False, scale: float = 1.0, yaw_deg: float = 0.0
) -> Episode:
    """One UE ADL trial at the station; its reach marked at the detected movement start.

    `mirrored`: the trial in a mirror on the station's centre line, the reach of the other
    hand to the other side (a left reach forward becomes a right reach forward). `scale`: by
    a person that much larger or smaller (about the resting hands). `yaw_deg`: by one standing
    turned that much, anticlockwise seen from above."""
    info = parse_trial_name(path)
    replay = MocapReplay(
        read_vicon_csv(path), snap=False, mirrored=mirrored, scale=scale, yaw_deg=yaw_deg
    )
    side = MIRRORED_SIDE[info.side] if mirrored else info.side
    label = UE_ADL_REGIONS.get((info.task, side), NO_REGION)
    start_s, end_s = replay.timing.start / replay.rate_hz, replay.timing.end / replay.rate_hz
    meta = {
        "source": "ue_adl",
        "trial": info.name + view_suffix(mirrored, scale, yaw_deg=yaw_deg),
        "participant": info.subject,
        "task": info.task,
        "side": side,
        "mirrored": mirrored,
        "scale": scale,
        "yaw_deg": yaw_deg,
        "target": replay.target.tolist(),
        "gaps": replay.gap_report.summary(),
    }
    return Episode(
        replay, replay.duration, (ReachMark(start_s, label, end_s),), {start_s: replay.hand}, {},
        meta,
    )  # fmt: skip


def view_suffix(mirrored: bool, scale: float, tempo: float = 1.0, yaw_deg: float = 0.0) -> str:
    """What a trial's name gets for a replay other than as recorded."""
    return (
        ("-mirrored" if mirrored else "")
        + ("" if scale == 1.0 else f"-x{scale:g}")
        + ("" if yaw_deg == 0.0 else f"-yaw{yaw_deg:g}")
        + ("" if tempo == 1.0 else f"-tempo{tempo:g}")
    )


def settled_target_regions(recording: Recording, labelling: LabelConfig) -> RegionVolumes:
    """A box around the hand point where each marked reach ends (its true end)."""
    hands = hand_points(recording, labelling)
    half = np.array(TARGET_HALF_SIZE_M)
    regions = {}
    for mark in recording.marks:
        if mark.region == NO_REGION or mark.end_s is None:
            continue
        near = np.abs(recording.stamps_s - mark.end_s) <= SETTLED_WINDOW_S
        if near.any() and np.isfinite(hands[near]).all(axis=1).any():
            centre = np.nanmedian(hands[near], axis=0)
            regions[mark.region] = (centre - half, centre + half)
    return regions


def record_ue_adl(
    recorder: SimulatedRecorder,
    path: str | Path,
    labelling: LabelConfig | None = None,
    *,
    mirrored: bool = False,
    scale: float = 1.0,
    yaw_deg: float = 0.0,
) -> Recording:
    """One UE ADL trial through the pipeline, its target box where the hand settles."""
    episode = ue_adl_episode(path, mirrored=mirrored, scale=scale, yaw_deg=yaw_deg)
    recording = recorder.record(episode)
    recording.regions = settled_target_regions(recording, labelling or LabelConfig())
    return recording
