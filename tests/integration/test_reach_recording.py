"""Recording training data on the bus: the simulator's worker marks its reaches on
`sim/reach_start`, and the recorder keeps the cluster messages and the marks."""

from __future__ import annotations

import threading

import numpy as np

from common import keys
from common.codec import encode
from common.messages import ReachStart, SimTruth
from common.runtime import ServiceRuntime
from services.predictor.recorder import BusRecorder
from services.predictor.recording import Recording
from services.workcell_sim.service import WorkcellSim
from services.workcell_sim.settings import WorkcellSimSettings
from tests.conftest import wait_for
from tests.reach_fixtures import clusters_message

CELL = "rec1"


def test_the_simulated_worker_marks_each_reach_when_it_starts(isolated_session):
    settings = WorkcellSimSettings(cell=CELL, instance="sim", mode="peer", seed=4,
                                   worker_delay_s=0.0, decoys=False)  # fmt: skip
    runtime = ServiceRuntime("workcell_sim", settings, session=isolated_session)
    marks: list[ReachStart] = []
    truths: dict[int, SimTruth] = {}
    runtime.subscribe(keys.reach_start(CELL), ReachStart, "probe_marks", marks.append)
    runtime.subscribe(keys.truth(CELL), SimTruth, "probe_truth",
                      lambda t: truths.setdefault(t.reach_start_ns or -1, t))  # fmt: skip
    sim = WorkcellSim(runtime, settings)
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: marks, 40, "a reach start mark")
    finally:
        runtime.close()
        thread.join(5)
    mark = marks[0]
    truth = wait_for(lambda: truths.get(mark.source_stamp_ns), 5, "the truth of that reach")
    assert mark.region == truth.reaching_region >= 0 and mark.hand == truth.reaching_hand
    assert len({m.source_stamp_ns for m in marks}) == len(marks)  # each reach marked once


def test_the_recorder_keeps_every_cluster_message_and_mark(isolated_session, tmp_path):
    recorder = BusRecorder(isolated_session, CELL)
    humans = isolated_session.declare_publisher(keys.humans(CELL))
    starts = isolated_session.declare_publisher(keys.reach_start(CELL))
    for i in range(30):
        humans.put(encode(clusters_message(CELL, i, 10.0 + i / 30, np.full((i, 3), 0.5))))
    stamp = round(10.2e9)
    starts.put(encode(ReachStart(cell=CELL, seq=0, stamp_ns=stamp, source_stamp_ns=stamp,
                                 region=2)))  # fmt: skip
    humans.put(b"not a message")

    def collected() -> bool:
        recorder.drain(0.05)
        builder = recorder.builder
        return builder.n_frames == 30 and len(builder.marks) == 1 and recorder.invalid == 1

    wait_for(collected, 10, "every message recorded")
    recorder.close()
    recording = Recording.load(recorder.builder.build().save(tmp_path / "session.npz"))
    assert recording.n_frames == 30 and recording.marks[0].region == 2
    assert recording.marks[0].start_s == 10.2 and len(recording.points_at(29)) == 29
