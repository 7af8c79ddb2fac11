"""The worker's motion sources as the simulator service uses them.

- procedural: an endless sequence of episodes; each episode is a `Worker` script generated
  from the seed and the episode number (walk in, reach and idle, walk out).
- mocap: the UE ADL trials of the chosen participants, replayed one after the other.
"""

from __future__ import annotations

from pathlib import Path

from services.workcell_sim.body import BodyDimensions, BodyPose
from services.workcell_sim.settings import WorkcellSimSettings
from services.workcell_sim.worker import NO_REACH, ReachTruth, Worker

EPISODE_S = 60.0


class MotionSourceError(Exception):
    """A motion source that cannot be built from the settings (e.g. no capture data)."""


class ProceduralEpisodes:
    """Procedural workers, one script per episode, deterministic for the seed."""

    def __init__(self, seed: int, episode_s: float = EPISODE_S) -> None:
        self._seed = seed
        self._episode_s = episode_s
        self._episode = -1
        self._worker: Worker | None = None
        self.dims = BodyDimensions()

    def _at(self, t: float) -> tuple[Worker, float]:
        episode = int(t // self._episode_s)
        if episode != self._episode:
            self._worker = Worker.from_seed(self._seed * 1000 + episode, self._episode_s)
            self._episode = episode
            self.dims = self._worker.dims
        return self._worker, t - episode * self._episode_s

    def pose_at(self, t: float) -> BodyPose | None:
        worker, local = self._at(t)
        return worker.pose_at(local)

    def truth_at(self, t: float) -> ReachTruth:
        worker, local = self._at(t)
        truth = worker.truth_at(local)
        if truth is NO_REACH or truth.start_s is None:
            return truth
        offset = t - local
        return truth._replace(start_s=truth.start_s + offset, end_s=truth.end_s + offset)


class Delayed:
    """A motion source whose worker appears only after `delay_s` (an empty cell before)."""

    def __init__(self, source, delay_s: float) -> None:
        self._source = source
        self._delay_s = delay_s

    @property
    def dims(self) -> BodyDimensions:
        return self._source.dims

    def pose_at(self, t: float) -> BodyPose | None:
        return None if t < self._delay_s else self._source.pose_at(t - self._delay_s)

    def truth_at(self, t: float) -> ReachTruth:
        if t < self._delay_s:
            return NO_REACH
        truth = self._source.truth_at(t - self._delay_s)
        if truth.start_s is None:
            return truth
        return truth._replace(start_s=truth.start_s + self._delay_s,
                              end_s=truth.end_s + self._delay_s)  # fmt: skip


def motion_source(settings: WorkcellSimSettings):
    if settings.motion == "procedural":
        source = ProceduralEpisodes(settings.seed)
    else:
        source = mocap_source(settings.mocap_path, settings.mocap_participants, settings.seed)
    return Delayed(source, settings.worker_delay_s) if settings.worker_delay_s > 0 else source


def mocap_source(root: Path, participants: list[str], seed: int):
    from services.workcell_sim.mocap_replay import MocapSequence

    if not root.is_dir():
        raise MotionSourceError(
            f"motion capture folder {root} not found: pass --mocap-path (HRC_MOCAP_PATH) "
            "pointing at the UE ADL database (ADL0NN/ folders of trial CSVs)"
        )
    try:
        return MocapSequence(root, participants, seed)
    except ValueError as exc:
        raise MotionSourceError(str(exc)) from None
