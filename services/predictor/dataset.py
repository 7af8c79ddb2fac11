"""Recordings to a training set: per-frame occupancy, labels, reach groups, F(t).

Consumes recordings (services.predictor.recording); produces `FrameTable`s (what a
recording boils down to for the predictor: the stamps, f(t) of every frame, the hand points,
the semi-automatic labels, and which reach each frame belongs to) and from them the feature
matrix, with the same gap rule as the online history. A FrameTable is small (the points are
gone), so evaluations cache them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from services.predictor import files
from services.predictor.features import FeatureConfig, FeatureHistory, occupancy
from services.predictor.labelling import LabelConfig, Reach, hand_points, label_frames
from services.predictor.recording import (
    ReachMark,
    Recording,
    RegionVolumes,
    regions_from_json,
    regions_to_json,
)

FORMAT = "hrc-frame-table"
FORMAT_VERSION = 1


@dataclass
class FrameTable:
    stamps_s: NDArray[np.float64]  # (N,)
    occupancy: NDArray[np.bool_]  # (N, n_voxels)
    hands: NDArray[np.float64]  # (N, 3) perceived hand point, NaN without points
    labels: NDArray[np.int64]  # (N,) semi-automatic labels
    reach_index: NDArray[np.int64]  # (N,) index of the latest mark at or before the frame, -1
    marks: tuple[ReachMark, ...]
    reaches: list[Reach]
    truth_hand: NDArray[np.float64] | None = None
    meta: dict = field(default_factory=dict)
    regions: RegionVolumes | None = None  # the recording's; None: from an older table file

    @property
    def n_frames(self) -> int:
        return len(self.stamps_s)

    def save(self, path: str | Path) -> Path:
        arrays = {
            "stamps_s": self.stamps_s,
            "occupancy": np.packbits(self.occupancy, axis=1),
            "hands": self.hands,
            "labels": self.labels,
            "reach_index": self.reach_index,
        }
        if self.truth_hand is not None:
            arrays["truth_hand"] = self.truth_hand
        header = {
            "n_voxels": int(self.occupancy.shape[1]),
            "marks": [[m.start_s, m.region, m.end_s] for m in self.marks],
            "reaches": [[r.start_s, r.mark_region, r.region, r.end_s] for r in self.reaches],
            "meta": self.meta,
        }
        if self.regions is not None:
            header["regions"] = regions_to_json(self.regions)
        return files.write(path, FORMAT, FORMAT_VERSION, header, arrays)

    @classmethod
    def load(cls, path: str | Path) -> FrameTable:
        header, data = files.read(path, FORMAT, FORMAT_VERSION, ValueError, "frame table")
        occupancy = np.unpackbits(data["occupancy"], axis=1, count=header["n_voxels"])
        return cls(
            stamps_s=data["stamps_s"], occupancy=occupancy.astype(bool), hands=data["hands"],
            labels=data["labels"], reach_index=data["reach_index"],
            marks=tuple(ReachMark(s, r, e) for s, r, e in header["marks"]),
            reaches=[Reach(s, m, r, e) for s, m, r, e in header["reaches"]],
            truth_hand=data.get("truth_hand"), meta=header["meta"],
            regions=regions_from_json(header["regions"]) if "regions" in header else None,
        )  # fmt: skip


def is_augmented(table: FrameTable) -> bool:
    """A training copy (mirrored, rescaled or retimed), not a recording as it was made."""
    meta = table.meta
    return (
        bool(meta.get("mirrored")) or meta.get("scale", 1.0) != 1.0 or meta.get("tempo", 1.0) != 1.0
    )


def frame_table(
    recording: Recording, features: FeatureConfig, labels: LabelConfig | None = None
) -> FrameTable:
    labels = labels or LabelConfig()
    hands = hand_points(recording, labels)
    frame_labels, reaches = label_frames(
        recording.stamps_s, hands, recording.marks, recording.regions, labels
    )
    starts = np.array([m.start_s for m in recording.marks])
    reach_index = np.searchsorted(starts, recording.stamps_s, side="right") - 1
    occ = np.array(
        [
            occupancy(recording.points_at(i), features).astype(bool)
            for i in range(recording.n_frames)
        ]
    ).reshape(-1, features.n_voxels)
    return FrameTable(
        recording.stamps_s,
        occ,
        hands,
        frame_labels,
        reach_index.astype(np.int64),
        recording.marks,
        reaches,
        recording.truth_hand,
        dict(recording.meta),
        dict(recording.regions),
    )


def retimed(table: FrameTable, tempo: float, period_s: float) -> FrameTable:
    """The recording as if its motion had gone `tempo` times as fast, seen at the same frame
    rate: frame j is the recorded frame nearest to `j * tempo` periods after the first, marks
    and reach ends are brought forward in step, labels go with their frames. Training data
    for people who move faster or slower than the ones recorded. A gap in the recording stays
    a gap: where no recorded frame is within half a period, there is no frame."""
    if tempo <= 0:
        raise ValueError(f"tempo must be positive, got {tempo}")
    if tempo == 1.0 or table.n_frames < 2:
        return table
    first = float(table.stamps_s[0])
    count = int(np.floor((table.stamps_s[-1] - first) / (period_s * tempo) + 1e-9)) + 1
    wanted = first + np.arange(count) * period_s * tempo
    after = np.clip(np.searchsorted(table.stamps_s, wanted), 1, table.n_frames - 1)
    before = after - 1
    nearest = np.where(
        np.abs(table.stamps_s[after] - wanted) < np.abs(wanted - table.stamps_s[before]),
        after,
        before,
    )
    kept = np.abs(table.stamps_s[nearest] - wanted) <= period_s / 2 + 1e-9
    frames, stamps = nearest[kept], first + np.flatnonzero(kept) * period_s

    def moved(t: float | None) -> float | None:
        return None if t is None else first + (t - first) / tempo

    marks = tuple(ReachMark(moved(m.start_s), m.region, moved(m.end_s)) for m in table.marks)
    starts = np.array([m.start_s for m in marks])
    return FrameTable(
        stamps_s=stamps,
        occupancy=table.occupancy[frames],
        hands=table.hands[frames],
        labels=table.labels[frames],
        reach_index=(np.searchsorted(starts, stamps, side="right") - 1).astype(np.int64),
        marks=marks,
        reaches=[replace(r, start_s=moved(r.start_s), end_s=moved(r.end_s)) for r in table.reaches],
        truth_hand=None if table.truth_hand is None else table.truth_hand[frames],
        meta={**table.meta, "tempo": tempo},
        regions=table.regions,
    )


def table_features(
    table: FrameTable, config: FeatureConfig
) -> tuple[NDArray[np.int8], NDArray[np.int64]]:
    """F(t) of every frame with an unbroken history behind it, and those frames' indices."""
    if table.occupancy.shape[1] != config.n_voxels:
        raise ValueError(
            f"the table has {table.occupancy.shape[1]} voxels, the features {config.n_voxels}"
        )
    history = FeatureHistory(config)
    rows, index = [], []
    for i in range(table.n_frames):
        vector = history.push(float(table.stamps_s[i]), table.occupancy[i].astype(np.int8))
        if vector is not None:
            rows.append(vector)
            index.append(i)
    matrix = np.array(rows, dtype=np.int8).reshape(-1, config.n_features)
    return matrix, np.array(index, dtype=np.int64)


@dataclass
class Dataset:
    features: NDArray[np.int8]  # (n, n_features)
    labels: NDArray[np.int64]  # (n,)
    groups: NDArray[np.int64]  # (n,) one id per trial (recording, reach): the split unit
    table: NDArray[np.int64]  # (n,) which table each row came from
    frame: NDArray[np.int64]  # (n,) the row's frame in its table


def build_dataset(tables: list[FrameTable], config: FeatureConfig) -> Dataset:
    parts = []
    group_base = 0
    for t, table in enumerate(tables):
        features, index = table_features(table, config)
        # Frames before the first mark form a trial of their own.
        groups = group_base + table.reach_index[index] + 1
        group_base += len(table.marks) + 1
        parts.append((features, table.labels[index], groups, np.full(len(index), t), index))
    if not parts:
        raise ValueError("no recordings")
    return Dataset(*(np.concatenate([p[k] for p in parts]) for k in range(5)))
