"""Replay of the UE ADL motion capture as the simulator's worker, trial after trial."""

from __future__ import annotations

import bisect
import logging
from pathlib import Path

import numpy as np

from services.workcell_sim.body import BodyDimensions, BodyPose
from services.workcell_sim.mocap import MocapFormatError, MocapReplay, list_trials, read_vicon_csv
from services.workcell_sim.worker import NO_REACH, ReachTruth

log = logging.getLogger(__name__)
PAUSE_S = 1.0  # the pose holds between trials, as a worker pausing between tasks


class MocapSequence:
    """The trials of some participants, replayed in a seeded order, looping forever."""

    def __init__(self, root: Path, participants: list[str], seed: int = 0) -> None:
        trials = list_trials(root, participants or None)
        if not trials:
            raise ValueError(f"no UE ADL trials of {participants} under {root}")
        order = np.random.default_rng(seed).permutation(len(trials))
        self._paths = [trials[i].path for i in order]
        self._replays: dict[int, MocapReplay] = {}
        self._starts = [0.0]
        self.dims = BodyDimensions()

    def _replay(self, index: int) -> MocapReplay | None:
        if index not in self._replays:
            path = self._paths[index % len(self._paths)]
            try:
                self._replays[index] = MocapReplay(read_vicon_csv(path))
            except (MocapFormatError, ValueError) as exc:
                log.warning("skipping trial %s: %s", path.name, exc)
                return None
            log.info("replaying %s (%s)", path.name, self._replays[index].gap_report.summary())
        return self._replays[index]

    def _locate(self, t: float) -> tuple[MocapReplay | None, float]:
        """The trial under way at `t` and the time since it started."""
        while self._starts[-1] <= t:
            index = len(self._starts) - 1
            replay = self._replay(index)
            length = (replay.duration if replay is not None else 0.0) + PAUSE_S
            self._starts.append(self._starts[-1] + length)
        index = bisect.bisect_right(self._starts, t) - 1
        return self._replay(index), t - self._starts[index]

    def pose_at(self, t: float) -> BodyPose | None:
        replay, local = self._locate(t)
        if replay is None:
            return None
        self.dims = replay.dims
        return replay.pose_at(local)

    def truth_at(self, t: float) -> ReachTruth:
        replay, local = self._locate(t)
        if replay is None:
            return NO_REACH
        truth = replay.truth_at(local)
        if truth.start_s is None:
            return truth
        offset = t - local
        return truth._replace(start_s=truth.start_s + offset, end_s=truth.end_s + offset)
