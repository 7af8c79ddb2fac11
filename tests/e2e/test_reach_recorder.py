"""`python -m services.predictor record` as an operator runs it: a process on the cell's
router, its session from the same HRC_* variables as the services'."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from common import keys
from common.codec import encode
from services.predictor.recording import Recording
from tests.reach_fixtures import clusters_message

pytestmark = pytest.mark.e2e


def test_record_takes_its_session_from_the_environment(secure_cell, tmp_path):
    cell = secure_cell
    out = tmp_path / "session.npz"
    env = {"HRC_CELL": cell.cell, "HRC_CONNECT": cell.endpoint, **cell.identity_env("observer")}
    argv = [sys.executable, "-m", "services.predictor", "record", "--out", str(out),
            "--duration", "6"]  # fmt: skip
    cell.start("recorder", argv, env)
    fusion = cell.session("sensor_fusion")
    humans = fusion.declare_publisher(keys.humans(cell.cell))
    points = np.random.default_rng(0).uniform([0.6, -0.3, 0.0], [1.2, 0.3, 0.6], (300, 3))
    rate = threading.Event()
    seq = 0
    # Frames at 30 Hz until the recorder has recorded its 6 s (or gives up).
    while cell.processes["recorder"].poll() is None and seq < 30 * 60:
        seq += 1
        humans.put(encode(clusters_message(cell.cell, seq, seq / 30.0, points)))
        rate.wait(1 / 30)
    assert cell.processes["recorder"].wait(30) == 0, cell.log("recorder")
    recording = Recording.load(out)
    assert recording.n_frames > 30, cell.log("recorder")
    assert len(recording.points_at(recording.n_frames - 1)) == len(points)
    fusion.close()
