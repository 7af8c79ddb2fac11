"""Quick reach recordings for tests: points on the procedural worker's body capsules.

No cameras and no perception (those are what `tools.reach_data.simulate` runs, at ~17 ms a
frame): the worker's capsules sampled on a 3 cm lattice of their surfaces at 30 Hz, with the
script's start marks. Enough to test the predictor's logic on realistic reaches, in seconds.
"""

from __future__ import annotations

import numpy as np

from common.messages import HumanClusters
from services.predictor.recording import ReachMark, Recording, RecordingBuilder
from services.workcell_sim.body import body_capsules
from services.workcell_sim.worker import Worker

FRAME_RATE_HZ = 30.0


def capsule_surface_points(capsules, spacing_m: float = 0.03) -> np.ndarray:
    parts = []
    for a, b, r in zip(capsules.a, capsules.b, capsules.radii, strict=True):
        axis = b - a
        length = float(np.linalg.norm(axis))
        u = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
        helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(u, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        steps = max(int(length / spacing_m), 1) + 1
        ring = max(int(2 * np.pi * r / spacing_m), 6)
        s = np.linspace(0.0, 1.0, steps)[:, None, None]
        angle = np.linspace(0, 2 * np.pi, ring, endpoint=False)[None, :, None]
        points = a + s * axis + r * (np.cos(angle) * e1 + np.sin(angle) * e2)
        parts.append(points.reshape(-1, 3))
    return np.vstack(parts).astype(np.float32)


def synthetic_recording(seed: int, duration_s: float = 30.0, **script) -> Recording:
    """`script`: options of `Worker.from_seed` (e.g. vary_body, reach_probability)."""
    script = {"walk_in": False, "walk_out": False, **script}
    worker = Worker.from_seed(seed, duration_s, **script)
    builder = RecordingBuilder(meta={"source": "synthetic", "seed": seed})
    for reach in worker.reaches:
        builder.add_mark(ReachMark(reach.start_s, reach.region, reach.end_s))
    for i in range(int(duration_s * FRAME_RATE_HZ)):
        t = i / FRAME_RATE_HZ
        pose = worker.pose_at(t)
        points = (
            np.zeros((0, 3))
            if pose is None
            else capsule_surface_points(body_capsules(pose, worker.dims))
        )
        truth = worker.truth_at(t)
        hand = None
        if pose is not None and truth.hand is not None:
            hand = pose[f"{truth.hand[0]}_hand"]
        builder.add_frame(t, points, hand)
    return builder.build()


def clusters_message(cell: str, seq: int, stamp_s: float, points: np.ndarray) -> HumanClusters:
    """The worker's points as sensor fusion would publish them: one person cluster."""
    stamp = round(stamp_s * 1e9)
    n = len(points)
    one = n > 0
    return HumanClusters(
        cell=cell, seq=seq, stamp_ns=stamp, source_stamp_ns=stamp,
        points=np.asarray(points, np.float32).reshape(-1, 3),
        temperatures_c=np.full(n, 33.0, np.float32), point_cluster=np.zeros(n, np.int32),
        ids=(1,) if one else (), labels=("person",) if one else (),
        confidences=(0.9,) if one else (),
    )  # fmt: skip
