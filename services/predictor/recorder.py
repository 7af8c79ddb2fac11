"""`record`: a training session from the bus to a recording file.

Consumes `perception/humans` (every message: the worker's points and their capture stamps)
and the start marks: `sim/reach_start` from the simulator's worker, and, with a keyboard, a
region number typed and Enter (the real cell's button: the start is the moment Enter is
pressed); produces a `Recording` file. Callbacks only decode and queue; the main loop does the
rest.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from common import keys
from common.codec import CodecError, decode
from common.messages import HumanClusters, ReachStart
from services.predictor.recording import ReachMark, Recording, RecordingBuilder
from services.predictor.service import worker_points

log = logging.getLogger(__name__)
Progress = Callable[[float, float, int, int], None]


class BusRecorder:
    def __init__(self, session: zenoh.Session, cell: str, max_queue: int = 4096) -> None:
        self._items: queue.Queue[HumanClusters | ReachMark] = queue.Queue(max_queue)
        self.dropped = 0
        self.invalid = 0
        self._subscribers = [
            session.declare_subscriber(keys.humans(cell), self._on_humans),
            session.declare_subscriber(keys.reach_start(cell), self._on_reach_start),
        ]
        self.builder = RecordingBuilder(meta={"source": "bus", "cell": cell})
        # The newest frame's capture stamp and when it arrived: a keyboard mark is put on the
        # frames' clock (a camera's or the simulator's), not on this machine's.
        self._clock: tuple[float, float] | None = None

    def _offer(self, item: HumanClusters | ReachMark) -> None:
        try:
            self._items.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def _on_humans(self, sample: zenoh.Sample) -> None:
        try:
            message = decode(HumanClusters, sample.payload.to_bytes())
            self._clock = (message.source_stamp_ns / 1e9, time.monotonic())
            self._offer(message)
        except CodecError as error:
            self.invalid += 1
            log.warning("ignored a malformed cluster message: %s", error)

    def _on_reach_start(self, sample: zenoh.Sample) -> None:
        try:
            start = decode(ReachStart, sample.payload.to_bytes())
        except CodecError as error:
            self.invalid += 1
            log.warning("ignored a malformed reach start: %s", error)
            return
        self._offer(ReachMark(start.source_stamp_ns / 1e9, start.region))

    def mark_now(self, region: int) -> None:
        """A start mark from the keyboard, at this moment on the frames' clock."""
        if self._clock is None:
            log.warning("no frame yet: the mark for region %d is ignored", region)
            return
        stamp_s, arrived = self._clock
        if region != -1 and region not in self.builder.regions:
            log.warning("region %d is not one of %s", region, sorted(self.builder.regions))
        self._offer(ReachMark(stamp_s + time.monotonic() - arrived, region))

    def drain(self, timeout_s: float) -> None:
        try:
            item = self._items.get(timeout=timeout_s)
        except queue.Empty:
            return
        while True:
            if isinstance(item, ReachMark):
                self.builder.add_mark(item)
                log.info("start mark: region %d at %.3f s", item.region, item.start_s)
            else:
                self.builder.add_frame(item.source_stamp_ns / 1e9, worker_points(item))
            try:
                item = self._items.get_nowait()
            except queue.Empty:
                return

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def read_keyboard_marks(recorder: BusRecorder, stop: threading.Event) -> threading.Thread:
    """A region number and Enter on stdin marks a reach starting now."""

    def loop() -> None:
        for line in sys.stdin:
            if stop.is_set():
                return
            text = line.strip()
            try:
                recorder.mark_now(int(text))
            except ValueError:
                log.warning("type a region number (-1 for none) and Enter, not %r", text)

    thread = threading.Thread(target=loop, name="keyboard-marks", daemon=True)
    thread.start()
    return thread


def record_session(
    session: zenoh.Session,
    cell: str,
    duration_s: float,
    out: Path,
    *,
    keyboard: bool = False,
    stop: threading.Event | None = None,
    progress: Progress | None = None,
) -> Recording:
    stop = stop or threading.Event()
    recorder = BusRecorder(session, cell)
    if keyboard:
        read_keyboard_marks(recorder, stop)
    start = time.monotonic()
    try:
        while not stop.is_set() and (elapsed := time.monotonic() - start) < duration_s:
            recorder.drain(0.1)
            if progress is not None:
                progress(
                    elapsed, duration_s, recorder.builder.n_frames, len(recorder.builder.marks)
                )
        recorder.drain(0.0)
    finally:
        # Also on Ctrl-C (SystemExit from the signal handler): the session is kept.
        recorder.close()
        recording = recorder.builder.build()
        recording.save(out)
        log.info("%s: %d frames, %d start marks", out, recording.n_frames, len(recording.marks))
    if recorder.dropped or recorder.invalid:
        log.warning("%d messages dropped (queue full), %d malformed", recorder.dropped,
                    recorder.invalid)  # fmt: skip
    return recording
