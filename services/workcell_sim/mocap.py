"""Replay of the UE ADL upper-limb motion capture as ``BodyPose`` frames in the cell.

Data: Vicon Nexus "Trajectories" CSV exports of seated participants reaching forward (F),
reaching across (A), drinking (D) and combing their hair (C) with the left or right hand
(see ``../shared/data/README.md`` beside the repository). The pipeline, step by step:

1. ``read_vicon_csv``: parse one export (metres, NaN where a sample is empty).
2. ``fill_gaps``: recover markers of the rigid four-marker clusters from the visible ones by a
   least-squares rigid fit (Kabsch) of the cluster's shape, then interpolate short gaps, and
   say in a ``GapReport`` what is still missing. In the UE ADL exports about 20 % of samples
   are empty, but nearly all of that is the anatomical landmarks (epicondyles, styloids,
   greater tubercles) that exist only in the static trial; occlusion gaps are rare.
3. ``SubjectCalibration``: from the static trial, the cluster shapes and where each joint
   centre lies in the frames of the clusters around it. Shoulder: the greater tubercle moved
   medially, back and down into the humeral head (``SHOULDER_FROM_TUBERCLE``); elbow: the
   epicondyle midpoint; wrist: the styloid midpoint; hand: the palm centre on the
   wrist-fingertip line.
4. ``joint_centres``: each joint is the mean of the estimates carried by the two clusters
   beside it. For the shoulder, a ball joint, the static offsets are only a prior: a
   functional fit over the trial (the point that moves rigidly with both the shoulder and the
   upper-arm cluster, as in the SCoRE method) refines them. Elbow and wrist keep their
   landmark offsets: for a hinge the functional centre is undetermined along the axis, and
   on these data refining them made segment lengths less consistent between trials.
5. Head, neck and pelvis are not measured. They are synthesised on a vertical trunk axis
   through the sternum marker, level with the shoulder line as calibrated in the static
   trial (so a shrug does not lift the head): neck 0.07 m, head centre 0.20 m above it, the
   body's sternum keypoint 0.13 m and the pelvis 0.50 m below, all scaled by the subject's
   arm length against the 1.75 m default body. The trunk's lean is not measured (one trunk
   marker) and is taken as upright, which the task instructions ("without moving their
   trunk") make nearly true.
6. ``Placement``: recorded axes (X right, Y forward, Z up) map to the cell (recorded forward is
   cell -x, recorded right is cell +y). The table height is estimated from the fingertips at
   rest; the hands' rest position goes to the worker's rest line (x = 0.96, y = 0). For the
   F/A reaches the whole recording is then translated horizontally so that the reaching hand
   at the end of the reach (midway between palm centre and fingertip, so both are in the box)
   lands on the centre of the nearest box, while the resting hands stay behind the near row.
7. ``MocapReplay``: poses at any time, and ground truth. The reach starts when the reaching
   hand's speed exceeds a threshold (5 % of its peak, at least 0.05 m/s) after rest and ends
   when it falls below it again near the farthest point from the start. F/A reaches get the
   region their target falls in; with the default placement F-L lands on region 3 and F-R on
   region 5 (near row, outer columns); A-L and A-R targets lie close to the midline and land
   on region 4, or on an outer near box for a subject who reaches far across. D/C get -1.
"""

from __future__ import annotations

import io
import logging
import re
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import butter, filtfilt

from services.workcell_sim.body import (
    HAND_CENTRE_FRACTION,
    KEYPOINT_INDEX,
    KEYPOINTS,
    BodyDimensions,
    BodyPose,
)
from services.workcell_sim.worker import (
    NO_REACH,
    REGION_CENTRES,
    REST_HAND_X,
    SHARED_AREA_X,
    STATION_XY,
    ReachTruth,
    region_of,
)

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]

TASKS = {"F": "reach forward", "A": "reach across", "D": "drinking", "C": "combing hair"}
SIDES = {"L": "left", "R": "right"}
_TRIAL_NAME = re.compile(r"^(?P<subject>[A-Za-z]+\d+)(?P<task>[FADC])(?P<side>[LR])(?P<rep>\d+)$")
_STATIC_NAME = re.compile(r"^(?P<subject>[A-Za-z]+\d+)_static$", re.IGNORECASE)
UNIT_SCALE = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}

CLUSTER_SEGMENTS = ("SHO", "UAR", "LAR", "HAN")
CLUSTERS: dict[str, tuple[str, ...]] = {
    f"{side}{segment}": tuple(f"{side}{segment}{i}" for i in range(1, 5))
    for side in SIDES
    for segment in CLUSTER_SEGMENTS
}
# The clusters on either side of each joint; the hand centre is carried by the hand alone.
JOINT_CLUSTERS: dict[str, tuple[str, ...]] = {
    "shoulder": ("SHO", "UAR"),
    "elbow": ("UAR", "LAR"),
    "wrist": ("LAR", "HAN"),
    "hand": ("HAN",),
}
# RMS misfit above which a cluster fit is not trusted: skin under a cluster (the hand's most)
# deforms it by a few millimetres, a swapped or mislabelled marker by centimetres.
RIGID_TOLERANCE_M = 0.010
MIN_SHAPE_FRAMES = 10  # complete frames a trial needs to supply its own cluster shapes
MAX_GAP_S = 0.2
# Glenohumeral centre from the greater-tubercle marker (medial, posterior, inferior), metres:
# the marker sits on the lateral top of the humeral head. Rounded from functional fits on
# the UE ADL combing trials; only a prior, refined per trial.
SHOULDER_FROM_TUBERCLE = (0.02, 0.015, 0.05)
# Weight of the static prior against the functional fit, per frame: a 2 cm departure from
# the prior costs as much as a 1 mm RMS misfit.
FUNCTIONAL_PRIOR_WEIGHT = 0.0025
MIN_FUNCTIONAL_FRAMES = 50
FUNCTIONAL_JOINTS = ("shoulder",)

DEFAULT_ARM = BodyDimensions().upper_arm_length + BodyDimensions().forearm_length
NECK_ABOVE_SHOULDERS = 0.07
HEAD_ABOVE_SHOULDERS = 0.20
HEAD_FORWARD = 0.03
STERNUM_BELOW_SHOULDERS = 0.13
PELVIS_BELOW_SHOULDERS = 0.50

REST_WINDOW_S = 0.3
FINGERTIP_ABOVE_TABLE = 0.015  # marker centre above the surface the fingertip rests on
HAND_ABOVE_TABLE = 0.04
REACH_SPEED_FRACTION = 0.05
REACH_MIN_SPEED = 0.05
REACH_SUSTAIN_S = 0.1  # the speed must stay above the threshold this long to start a reach
REST_CLEARANCE = 0.02
MAX_SNAP_M = 0.25

RECORDED_TO_CELL = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
UP = np.array([0.0, 0.0, 1.0])


class MocapFormatError(ValueError):
    """A file that is not a Vicon trajectories export this reader understands."""


# --- Trials ------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrialInfo:
    """What a file name says: ``ADL001FR3`` is subject ADL001, forward reach, right, rep 3."""

    path: Path
    subject: str
    task: str | None  # F, A, D, C; None for the static trial or an unknown name
    side: str | None  # L, R
    repetition: int | None

    @property
    def is_static(self) -> bool:
        return bool(_STATIC_NAME.match(self.path.stem))

    @property
    def name(self) -> str:
        return self.path.stem


def parse_trial_name(path: str | Path) -> TrialInfo:
    path = Path(path)
    m = _TRIAL_NAME.match(path.stem)
    if m:
        side, rep = m["side"], int(m["rep"])
        return TrialInfo(path, m["subject"].upper(), m["task"], side, rep)
    m = _STATIC_NAME.match(path.stem)
    subject = m["subject"].upper() if m else path.stem
    return TrialInfo(path, subject, None, None, None)


@dataclass(frozen=True, eq=False)
class MocapTrial:
    """One trial's marker trajectories: ``positions`` (T, M, 3) in metres, NaN where empty."""

    info: TrialInfo
    rate_hz: float
    marker_names: tuple[str, ...]
    positions: Array
    frames: NDArray[np.int64]

    @property
    def subject(self) -> str:
        return self.info.subject

    @property
    def task(self) -> str | None:
        return self.info.task

    @property
    def side(self) -> str | None:
        return self.info.side

    @property
    def repetition(self) -> int | None:
        return self.info.repetition

    @property
    def path(self) -> Path:
        return self.info.path

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.n_frames - 1) / self.rate_hz

    @property
    def times(self) -> Array:
        return np.arange(self.n_frames) / self.rate_hz

    def has(self, name: str) -> bool:
        return name in self.marker_names

    def index(self, name: str) -> int:
        return self.marker_names.index(name)

    def marker(self, name: str) -> Array:
        """Trajectory (T, 3) of one marker; all NaN if the trial does not have it."""
        if not self.has(name):
            return np.full((self.n_frames, 3), np.nan)
        return self.positions[:, self.index(name)]

    def with_positions(self, positions: Array) -> MocapTrial:
        return replace(self, positions=positions)


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.split(",")]


def _parse_header(lines: list[str], path: Path) -> tuple[float, list[str], str, float]:
    """Rate, marker names (without subject prefix), subject and unit scale of an export."""
    if len(lines) < 6:
        raise MocapFormatError(f"{path}: too short for a Vicon export ({len(lines)} lines)")
    if _cells(lines[0])[0].lower() != "trajectories":
        raise MocapFormatError(f"{path}: line 1 should be 'Trajectories', got {lines[0][:40]!r}")
    try:
        rate = float(_cells(lines[1])[0])
    except ValueError:
        raise MocapFormatError(f"{path}: line 2 should be the frame rate") from None
    if not (np.isfinite(rate) and rate > 0):
        raise MocapFormatError(f"{path}: frame rate {rate} is not positive")
    cells = _cells(lines[2])
    labels = cells[2::3]
    while labels and not labels[-1]:
        labels.pop()
    between = [c for i, c in enumerate(cells) if i < 2 or (i - 2) % 3]
    if not labels or not all(labels) or any(between):
        raise MocapFormatError(f"{path}: line 3 should name a marker every third column")
    subjects = {label.rsplit(":", 1)[0] for label in labels if ":" in label}
    names = [label.rsplit(":", 1)[-1] for label in labels]
    if len(set(names)) != len(names):
        raise MocapFormatError(f"{path}: duplicate marker names on line 3")
    header = _cells(lines[3])
    expected = ["frame", "sub frame"] + ["x", "y", "z"] * len(names)
    if [c.lower() for c in header[: len(expected)]] != expected:
        raise MocapFormatError(f"{path}: line 4 should be 'Frame,Sub Frame,X,Y,Z,...'")
    units = {c.lower() for c in _cells(lines[4])[2:] if c}
    if len(units) != 1 or not units <= UNIT_SCALE.keys():
        raise MocapFormatError(f"{path}: line 5 should give one unit of {sorted(UNIT_SCALE)}")
    subject = subjects.pop() if len(subjects) == 1 else ""
    return rate, names, subject, UNIT_SCALE[units.pop()]


_EMPTY_CELL = re.compile(r"(^|,)(?=,|$)", re.MULTILINE)


def _parse_rows(rows: list[str], n_columns: int, path: Path, first_line: int) -> Array:
    """Numbers of the data rows, NaN for empty cells; row-by-row errors name the line."""
    padded = []
    for i, row in enumerate(rows):
        extra = n_columns - (row.count(",") + 1)
        if extra < 0 and row.rstrip(", "):
            tail = row.split(",")[n_columns:]
            if any(c.strip() for c in tail):
                raise MocapFormatError(f"{path}:{first_line + i}: more columns than markers")
            row = ",".join(row.split(",")[:n_columns])
        padded.append(row + "," * max(extra, 0))
    text = _EMPTY_CELL.sub(r"\1nan", "\n".join(padded))
    try:
        return np.loadtxt(io.StringIO(text), delimiter=",", ndmin=2)
    except ValueError:
        for i, row in enumerate(text.splitlines()):
            try:
                [float(c) for c in row.split(",")]
            except ValueError:
                raise MocapFormatError(
                    f"{path}:{first_line + i}: not a number in {row[:60]!r}"
                ) from None
        raise MocapFormatError(f"{path}: unreadable data rows") from None


def read_vicon_csv(path: str | Path) -> MocapTrial:
    """Read a Vicon Nexus trajectories export (the first section of the file)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MocapFormatError(f"{path}: not UTF-8 text ({exc.reason})") from None
    lines = text.splitlines()
    rate, names, subject, scale = _parse_header(lines, path)
    rows = []
    for line in lines[5:]:
        if not line.strip(", \t"):
            break  # a blank line ends the trajectories section
        rows.append(line)
    if not rows:
        raise MocapFormatError(f"{path}: no data rows")
    data = _parse_rows(rows, 2 + 3 * len(names), path, first_line=6)
    frames = data[:, 0]
    if np.isnan(frames).any() or np.any(frames != np.round(frames)):
        raise MocapFormatError(f"{path}: the Frame column must hold whole numbers")
    positions = data[:, 2:].reshape(len(rows), len(names), 3) * scale
    # A sample with any coordinate missing is missing.
    positions[np.isnan(positions).any(axis=2)] = np.nan
    info = parse_trial_name(path)
    if subject and info.subject != subject.upper():
        info = replace(info, subject=subject.upper())
    return MocapTrial(info, rate, tuple(names), positions, frames.astype(np.int64))


def _subject_id(participant: str | int) -> str:
    return f"ADL{participant:03d}" if isinstance(participant, int) else participant.upper()


def list_trials(
    root: str | Path, participants: Iterable[str | int] | None = None
) -> list[TrialInfo]:
    """Task trials (not static) under ``root``, by subject, task (F, A, D, C), side, rep."""
    wanted = None if participants is None else {_subject_id(p) for p in participants}
    infos = [parse_trial_name(p) for p in sorted(Path(root).rglob("*.csv"))]
    infos = [i for i in infos if i.task and (wanted is None or i.subject in wanted)]
    order = list(TASKS)
    return sorted(infos, key=lambda i: (i.subject, order.index(i.task), i.side, i.repetition))


def find_static(trial: MocapTrial | TrialInfo | str | Path) -> Path | None:
    """The static calibration trial of a trial's subject, next to the trial's file."""
    info = trial.info if isinstance(trial, MocapTrial) else trial
    info = info if isinstance(info, TrialInfo) else parse_trial_name(info)
    for candidate in info.path.parent.glob("*.csv"):
        parsed = parse_trial_name(candidate)
        if parsed.is_static and parsed.subject == info.subject:
            return candidate
    return None


# --- Rigid clusters ----------------------------------------------------------------------
def kabsch(source: ArrayLike, target: ArrayLike) -> tuple[Array, Array]:
    """Rotation R and translation t minimising sum |R source_i + t - target_i|^2."""
    rotations, translations, _ = _batch_kabsch(
        np.asarray(source, dtype=float),
        np.asarray(target, dtype=float)[None],
        np.ones((1, len(source)), dtype=bool),
    )
    return rotations[0], translations[0]


def _batch_kabsch(
    reference: Array, observed: Array, visible: NDArray[np.bool_]
) -> tuple[Array, Array, Array]:
    """Per-frame rigid fit of ``reference`` (N, 3) onto the visible ``observed`` (T, N, 3).

    Returns rotations (T, 3, 3), translations (T, 3) and the RMS misfit (T,), NaN where
    fewer than three markers are visible.
    """
    w = visible.astype(float)
    count = w.sum(axis=1)
    ok = count >= 3
    safe = np.maximum(count, 1.0)[:, None]
    obs = np.where(visible[..., None], observed, 0.0)
    ref_c = (w @ reference) / safe
    obs_c = np.einsum("tn,tni->ti", w, obs) / safe
    a = reference[None] - ref_c[:, None]
    b = obs - obs_c[:, None]
    h = np.einsum("tn,tni,tnj->tij", w, a, b)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("tji,tkj->tik", vt, u)))
    d[d == 0] = 1.0
    fix = np.ones((len(d), 3))
    fix[:, 2] = d
    rotations = np.einsum("tji,tj,tkj->tik", vt, fix, u)
    translations = obs_c - np.einsum("tij,tj->ti", rotations, ref_c)
    fitted = np.einsum("tij,nj->tni", rotations, reference) + translations[:, None]
    misfit = np.sqrt(np.einsum("tn,tn->t", w, ((fitted - obs) ** 2).sum(axis=2)) / safe[:, 0])
    misfit[~ok] = np.nan
    rotations[~ok] = np.nan
    translations[~ok] = np.nan
    return rotations, translations, misfit


def cluster_shape(trial: MocapTrial, cluster: str, min_frames: int = 1) -> Array | None:
    """A cluster's centred shape (4, 3) from the frames where all of its markers are visible."""
    names = CLUSTERS[cluster]
    if not all(trial.has(n) for n in names):
        return None
    points = trial.positions[:, [trial.index(n) for n in names]]
    full = points[~np.isnan(points).any(axis=(1, 2))]
    if len(full) < max(min_frames, 1):
        return None
    first = full[0] - full[0].mean(axis=0)
    # Align every frame onto the first before averaging, so motion does not blur the shape.
    rotations, translations, _ = _batch_kabsch(first, full, np.ones(full.shape[:2], dtype=bool))
    inverse = np.einsum("tji,tnj->tni", rotations, full - translations[:, None])
    shape = inverse.mean(axis=0)
    return shape - shape.mean(axis=0)


@dataclass(frozen=True)
class ClusterFit:
    """Per-frame pose of a cluster's reference shape: x_world = R x_ref + t."""

    rotations: Array
    translations: Array
    valid: NDArray[np.bool_]

    def carry(self, local: Array) -> Array:
        """Trajectory (T, 3) of a point fixed in the cluster, NaN where the fit is invalid."""
        points = np.einsum("tij,j->ti", self.rotations, local) + self.translations
        points[~self.valid] = np.nan
        return points


def fit_cluster(trial: MocapTrial, cluster: str, shape: Array) -> ClusterFit:
    names = CLUSTERS[cluster]
    n_frames = trial.n_frames
    if not all(trial.has(n) for n in names):
        nan = np.full((n_frames, 3), np.nan)
        return ClusterFit(np.full((n_frames, 3, 3), np.nan), nan, np.zeros(n_frames, bool))
    observed = trial.positions[:, [trial.index(n) for n in names]]
    rotations, translations, misfit = _batch_kabsch(shape, observed, ~np.isnan(observed[..., 0]))
    valid = misfit <= RIGID_TOLERANCE_M
    misfits = int(np.sum(misfit > RIGID_TOLERANCE_M))
    if misfits:
        logger.warning("%s %s: %d frames misfit the shape", trial.info.name, cluster, misfits)
    return ClusterFit(rotations, translations, valid)


# --- Gaps --------------------------------------------------------------------------------
@dataclass(frozen=True)
class GapReport:
    """Missing data of one trial: per marker before and after filling, and per joint centre.

    Fractions are of the trial's frames. ``absent_markers`` were never recorded in the trial
    (in UE ADL: the static-only anatomical landmarks); ``unfilled_markers`` still have gaps.
    """

    trial: str
    n_frames: int
    missing_before: dict[str, float]
    missing_after: dict[str, float]
    filled_rigid: dict[str, int]
    filled_interpolated: dict[str, int]
    joints_missing: dict[str, float] = field(default_factory=dict)

    @property
    def absent_markers(self) -> tuple[str, ...]:
        return tuple(m for m, f in self.missing_before.items() if f >= 1.0)

    @property
    def unfilled_markers(self) -> tuple[str, ...]:
        return tuple(m for m, f in self.missing_after.items() if 0.0 < f < 1.0)

    def overall_missing(self, after: bool = False, include_absent: bool = True) -> float:
        fractions = self.missing_after if after else self.missing_before
        absent = set(self.absent_markers)
        values = [f for m, f in fractions.items() if include_absent or m not in absent]
        return float(np.mean(values)) if values else 0.0

    def summary(self) -> str:
        return (
            f"{self.trial}: {self.overall_missing():.1%} of samples empty "
            f"({self.overall_missing(include_absent=False):.2%} excluding "
            f"{len(self.absent_markers)} absent markers); after filling "
            f"{self.overall_missing(True, False):.2%}; joints missing: "
            + (", ".join(f"{j} {f:.1%}" for j, f in self.joints_missing.items() if f > 0) or "none")
        )


def _missing_fraction(positions: Array, names: tuple[str, ...]) -> dict[str, float]:
    empty = np.isnan(positions[..., 0]).mean(axis=0)
    return {name: float(f) for name, f in zip(names, empty, strict=True)}


def reconstruct_clusters(
    trial: MocapTrial, shapes: dict[str, Array]
) -> tuple[Array, dict[str, int]]:
    """Fill cluster markers missing in frames where at least three of the four are visible."""
    positions = trial.positions.copy()
    filled: dict[str, int] = {}
    for cluster, shape in shapes.items():
        fit = fit_cluster(trial, cluster, shape)
        for k, name in enumerate(CLUSTERS[cluster]):
            column = positions[:, trial.index(name)]
            hole = np.isnan(column[:, 0]) & fit.valid
            column[hole] = fit.carry(shape[k])[hole]
            filled[name] = int(hole.sum())
    return positions, filled


def _runs(missing: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(start, stop) of every run of True."""
    edges = np.diff(np.concatenate([[0], missing.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _fill_run(series: Array, start: int, stop: int, support: int = 10) -> bool:
    """Interpolate series[start:stop] (T, 3) from valid samples around it; False if it can't."""
    lo, hi = max(0, start - support), min(len(series), stop + support)
    idx = np.arange(lo, hi)
    known = idx[~np.isnan(series[lo:hi, 0])]
    before, after = known[known < start], known[known >= stop]
    if len(before) == 0 or len(after) == 0:
        return False  # no extrapolation at the ends of a trial
    gap = np.arange(start, stop)
    if len(before) >= 2 and len(after) >= 2:
        series[gap] = CubicSpline(known, series[known], axis=0)(gap)
    else:
        for c in range(3):
            series[gap, c] = np.interp(gap, known, series[known, c])
    return True


def interpolate_gaps(
    positions: Array, rate_hz: float, max_gap_s: float = MAX_GAP_S
) -> tuple[Array, NDArray[np.int64]]:
    """Interpolate interior gaps of at most ``max_gap_s`` in (T, M, 3) or (T, 3) trajectories.

    Cubic through the samples around a gap, linear when there are too few. Returns the filled
    copy and how many samples of each trajectory were filled.
    """
    out = positions.copy()
    series_view = out[:, None] if out.ndim == 2 else out
    max_frames = int(np.floor(max_gap_s * rate_hz + 1e-9))
    counts = np.zeros(series_view.shape[1], dtype=np.int64)
    for m in range(series_view.shape[1]):
        series = series_view[:, m]
        missing = np.isnan(series[:, 0])
        if missing.all() or not missing.any():
            continue
        for start, stop in _runs(missing):
            if stop - start <= max_frames and _fill_run(series, start, stop):
                counts[m] += stop - start
    return out, counts


def fill_gaps(
    trial: MocapTrial, shapes: dict[str, Array] | None = None, max_gap_s: float = MAX_GAP_S
) -> tuple[MocapTrial, GapReport]:
    """Rigid-cluster reconstruction, then interpolation of short gaps.

    A cluster's shape is learned from the trial's own frames where all four markers are
    visible (it then matches this trial's skin and marker placement best); ``shapes`` (from
    the static trial) stand in for clusters the trial rarely sees complete.
    """
    shapes = dict(shapes or {})
    for cluster in CLUSTERS:
        learned = cluster_shape(trial, cluster, MIN_SHAPE_FRAMES)
        if learned is not None:
            shapes[cluster] = learned
    positions, rigid = reconstruct_clusters(trial, shapes)
    positions, interpolated = interpolate_gaps(positions, trial.rate_hz, max_gap_s)
    names = trial.marker_names
    report = GapReport(
        trial=trial.info.name,
        n_frames=trial.n_frames,
        missing_before=_missing_fraction(trial.positions, names),
        missing_after=_missing_fraction(positions, names),
        filled_rigid={n: rigid.get(n, 0) for n in names},
        filled_interpolated={n: int(c) for n, c in zip(names, interpolated, strict=True)},
    )
    return trial.with_positions(positions), report


# --- Calibration and joint centres -------------------------------------------------------
def _horizontal_unit(v: Array) -> Array:
    """Unit horizontal part of vectors (..., 3)."""
    h = np.array(v, dtype=float)
    h[..., 2] = 0.0
    return h / np.linalg.norm(h, axis=-1, keepdims=True)


def _mean_point(trial: MocapTrial, *names: str) -> Array:
    """Mean over the trial of the midpoint of the named markers (NaN if never all seen)."""
    points = np.stack([trial.marker(n) for n in names]).mean(axis=0)
    seen = ~np.isnan(points[:, 0])
    return points[seen].mean(axis=0) if seen.any() else np.full(3, np.nan)


@dataclass(frozen=True)
class SubjectCalibration:
    """What the static trial teaches about one subject.

    ``shapes``: cluster reference shapes, centred, in the static trial's axes. ``joints``:
    joint-centre priors relative to each carrying cluster's centroid in those axes, keyed
    (joint, cluster), e.g. ("r_elbow", "RUAR"). ``shoulder_line``: the shoulder midpoint
    relative to the sternum marker as (forward, up) offsets.
    """

    subject: str
    shapes: dict[str, Array]
    joints: dict[tuple[str, str], Array]
    fingertips: dict[str, Array]
    shoulder_line: tuple[float, float]
    arm_length: float

    @classmethod
    def load(cls, static_path: str | Path) -> SubjectCalibration:
        return cls.from_trial(read_vicon_csv(static_path))

    @classmethod
    def from_trial(cls, trial: MocapTrial) -> SubjectCalibration:
        """Calibrate from any trial in which the anatomical landmarks are visible."""
        shapes = {c: s for c in CLUSTERS if (s := cluster_shape(trial, c)) is not None}
        centroid = {c: _mean_point(trial, *CLUSTERS[c]) for c in shapes}
        right = _horizontal_unit(centroid["RSHO"] - centroid["LSHO"])
        forward = np.cross(UP, right)
        centres, tips = {}, {}
        for side, prefix in (("L", "l"), ("R", "r")):
            medial = right if side == "L" else -right
            m, p, i = SHOULDER_FROM_TUBERCLE
            wrist = _mean_point(trial, f"{side}SPR", f"{side}SPU")
            tip = _mean_point(trial, f"{side}FTP")
            centres[f"{prefix}_shoulder"] = (
                _mean_point(trial, f"{side}GTH") + m * medial - p * forward - i * UP
            )
            centres[f"{prefix}_elbow"] = _mean_point(trial, f"{side}LEP", f"{side}MEP")
            centres[f"{prefix}_wrist"] = wrist
            centres[f"{prefix}_hand"] = wrist + HAND_CENTRE_FRACTION * (tip - wrist)
            tips[f"{prefix}_fingertip"] = tip - centroid.get(f"{side}HAN", np.nan)
        missing = [name for name, c in centres.items() if np.isnan(c).any()]
        if missing:
            raise MocapFormatError(f"{trial.info.name}: cannot calibrate {missing}: no landmarks")
        joints = {}
        for name, centre in centres.items():
            side = name[0].upper()
            for segment in JOINT_CLUSTERS[name.split("_")[1]]:
                if f"{side}{segment}" in shapes:
                    joints[(name, f"{side}{segment}")] = centre - centroid[f"{side}{segment}"]
        sternum = _mean_point(trial, "STRN")
        if np.isnan(sternum).any():
            raise MocapFormatError(f"{trial.info.name}: cannot calibrate without STRN")
        to_line = 0.5 * (centres["l_shoulder"] + centres["r_shoulder"]) - sternum
        arms = [
            np.linalg.norm(centres[f"{s}_shoulder"] - centres[f"{s}_elbow"])
            + np.linalg.norm(centres[f"{s}_elbow"] - centres[f"{s}_wrist"])
            for s in "lr"
        ]
        return cls(
            subject=trial.subject,
            shapes=shapes,
            joints=joints,
            fingertips=tips,
            shoulder_line=(float(to_line @ forward), float(to_line[2])),
            arm_length=float(np.mean(arms)),
        )


def _functional_offsets(
    fit_a: ClusterFit, fit_b: ClusterFit, prior_a: Array, prior_b: Array
) -> tuple[Array, Array]:
    """Offsets of a joint centre in two clusters so that both carry it to the same place.

    Minimises mean |R_a c_a + t_a - R_b c_b - t_b|^2 + w (|c_a - prior_a|^2 + |c_b - prior_b|^2)
    over the frames where both clusters are seen: a regularised SCoRE fit.
    """
    both = fit_a.valid & fit_b.valid
    n = int(both.sum())
    if n < MIN_FUNCTIONAL_FRAMES:
        return prior_a, prior_b
    ra, ta = fit_a.rotations[both], fit_a.translations[both]
    rb, tb = fit_b.rotations[both], fit_b.translations[both]
    cross = np.einsum("tji,tjk->ik", ra, rb) / n  # mean R_a^T R_b
    w = FUNCTIONAL_PRIOR_WEIGHT
    normal = np.block([[(1 + w) * np.eye(3), -cross], [-cross.T, (1 + w) * np.eye(3)]])
    gap = tb - ta
    rhs = np.concatenate(
        [
            np.einsum("tji,tj->i", ra, gap) / n + w * prior_a,
            -np.einsum("tji,tj->i", rb, gap) / n + w * prior_b,
        ]
    )
    solution = np.linalg.solve(normal, rhs)
    return solution[:3], solution[3:]


@dataclass(frozen=True)
class JointCentres:
    """Joint and landmark trajectories (T, 3) of one trial in the recorded frame."""

    points: dict[str, Array]
    rate_hz: float

    def __getitem__(self, name: str) -> Array:
        return self.points[name]

    def missing(self) -> dict[str, float]:
        return {k: float(np.isnan(v[:, 0]).mean()) for k, v in self.points.items()}

    def segment_lengths(self, side: str) -> dict[str, Array]:
        """Per-frame upper arm, forearm and wrist-to-fingertip lengths of side 'l' or 'r'."""
        p = self.points
        return {
            "upper_arm": np.linalg.norm(p[f"{side}_shoulder"] - p[f"{side}_elbow"], axis=1),
            "forearm": np.linalg.norm(p[f"{side}_elbow"] - p[f"{side}_wrist"], axis=1),
            "hand": np.linalg.norm(p[f"{side}_wrist"] - p[f"{side}_fingertip"], axis=1),
        }


def joint_centres(trial: MocapTrial, calibration: SubjectCalibration) -> JointCentres:
    """Shoulder, elbow, wrist and hand centres, fingertips and the sternum marker."""
    fits = {c: fit_cluster(trial, c, s) for c, s in calibration.shapes.items()}
    points: dict[str, Array] = {}
    for side, prefix in (("L", "l"), ("R", "r")):
        for joint, segments in JOINT_CLUSTERS.items():
            name = f"{prefix}_{joint}"
            carriers = [
                f"{side}{s}" for s in segments if (name, f"{side}{s}") in calibration.joints
            ]
            offsets = [calibration.joints[(name, c)] for c in carriers]
            if not carriers:
                points[name] = np.full((trial.n_frames, 3), np.nan)
                continue
            if len(carriers) == 2 and joint in FUNCTIONAL_JOINTS:
                offsets = list(_functional_offsets(fits[carriers[0]], fits[carriers[1]], *offsets))
            estimates = np.stack([fits[c].carry(o) for c, o in zip(carriers, offsets, strict=True)])
            points[name] = _nanmean(estimates)
        tip = trial.marker(f"{side}FTP").copy()
        hand_fit = fits.get(f"{side}HAN")
        offset = calibration.fingertips.get(f"{prefix}_fingertip")
        if hand_fit is not None and offset is not None and not np.isnan(offset).any():
            lost = np.isnan(tip[:, 0])
            tip[lost] = hand_fit.carry(offset)[lost]
        points[f"{prefix}_fingertip"] = tip
    points["sternum_marker"] = trial.marker("STRN").copy()
    return JointCentres(points, trial.rate_hz)


def _nanmean(stack: Array) -> Array:
    """Mean over axis 0 ignoring NaN, NaN where every estimate is NaN (without a warning)."""
    seen = ~np.isnan(stack)
    total = np.where(seen, stack, 0.0).sum(axis=0)
    count = seen.sum(axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def synthesize_pose_frames(centres: JointCentres, calibration: SubjectCalibration) -> Array:
    """Keypoints (T, K, 3) in the recorded frame; head, neck and pelvis are synthesised."""
    p = centres.points
    scale = calibration.arm_length / DEFAULT_ARM
    right = _horizontal_unit(p["r_shoulder"] - p["l_shoulder"])
    forward = np.cross(UP, right)
    ahead, above = calibration.shoulder_line
    line = p["sternum_marker"] + ahead * forward + above * UP
    frames = np.full((len(line), len(KEYPOINTS), 3), np.nan)
    synthetic = {
        "neck": line + NECK_ABOVE_SHOULDERS * scale * UP,
        "head": line + scale * (HEAD_ABOVE_SHOULDERS * UP + HEAD_FORWARD * forward),
        "sternum": line - STERNUM_BELOW_SHOULDERS * scale * UP,
        "pelvis": line - PELVIS_BELOW_SHOULDERS * scale * UP,
    }
    for name in KEYPOINTS:
        frames[:, KEYPOINT_INDEX[name]] = synthetic[name] if name in synthetic else p[name]
    return frames


# --- Reach timing, placement -------------------------------------------------------------
@dataclass(frozen=True)
class ReachTiming:
    """Frames of a reach: start (speed up after rest), end (slowed down near the far point)."""

    start: int
    end: int
    peak: int


def _bridge_nan(series: Array) -> Array:
    """Copy of (T, ...) samples with NaN replaced linearly, held at the ends; all-NaN stays."""
    out = np.array(series, dtype=float)
    flat = out.reshape(len(out), -1)
    for c in range(flat.shape[1]):
        seen = ~np.isnan(flat[:, c])
        if seen.any() and not seen.all():
            flat[:, c] = np.interp(np.arange(len(flat)), np.flatnonzero(seen), flat[seen, c])
    return out


def _rest_frames(rate_hz: float) -> int:
    """Frames at the start of a trial during which the hands rest on the table."""
    return max(1, int(REST_WINDOW_S * rate_hz))


def _smooth(points: Array, rate_hz: float, cutoff_hz: float = 10.0) -> Array:
    """Zero-lag 4th-order low-pass, as the dataset's own processing does."""
    filled = _bridge_nan(points)
    if np.isnan(filled).any() or len(filled) <= 15 or cutoff_hz >= rate_hz / 2:
        return filled
    b, a = butter(4, cutoff_hz / (rate_hz / 2))
    return filtfilt(b, a, filled, axis=0)


def detect_reach(hand: Array, rate_hz: float) -> ReachTiming:
    """Start and end of the main movement of a hand trajectory (T, 3)."""
    smooth = _smooth(hand, rate_hz)
    speed = np.linalg.norm(np.gradient(smooth, axis=0), axis=1) * rate_hz
    rest = np.median(smooth[: _rest_frames(rate_hz)], axis=0)
    distance = np.linalg.norm(smooth - rest, axis=1)
    far = int(np.argmax(distance))
    peak = int(np.argmax(speed[: far + 1]))
    threshold = max(REACH_MIN_SPEED, REACH_SPEED_FRACTION * float(speed[peak]))
    # The first sustained rise above the threshold: a drinking reach pauses at the cup before
    # its fastest part, so "the last slow frame before the peak" would start too late.
    fast = speed[: peak + 1] >= threshold
    sustain = max(1, int(REACH_SUSTAIN_S * rate_hz))
    sustained = np.flatnonzero(np.convolve(fast, np.ones(sustain), "valid") >= sustain)
    start = int(sustained[0]) if len(sustained) else int(np.argmax(fast))
    after = np.arange(peak, len(speed))
    arrived = after[(speed[after] < threshold) & (distance[after] >= 0.8 * distance[far])]
    end = int(arrived[0]) if len(arrived) else far
    return ReachTiming(start=min(start, peak), end=max(end, peak), peak=peak)


@dataclass(frozen=True)
class Placement:
    """Recorded frame to cell: p_cell = rotation @ p_recorded + offset."""

    offset: Array
    rotation: Array = field(default_factory=lambda: RECORDED_TO_CELL.copy())

    def apply(self, points: ArrayLike) -> Array:
        return np.asarray(points, dtype=float) @ self.rotation.T + self.offset

    def shifted(self, delta: ArrayLike) -> Placement:
        return Placement(self.offset + np.asarray(delta, dtype=float), self.rotation)

    def mirrored(self, centre_y: float = STATION_XY[1]) -> Placement:
        """This placement seen in a mirror on the vertical plane y = `centre_y` (the
        station's centre line): the same motion made by a person of the other handedness."""
        flip = np.diag([1.0, -1.0, 1.0])
        offset = flip @ self.offset + np.array([0.0, 2.0 * centre_y, 0.0])
        return Placement(offset, flip @ self.rotation)


def estimate_table_z(centres: JointCentres) -> float:
    """Table height from the fingertips (or hands) resting on it at the start of the trial."""
    window = _rest_frames(centres.rate_hz)
    tips = np.concatenate([centres[f"{s}_fingertip"][:window, 2] for s in "lr"])
    if np.isfinite(tips).any():
        return float(np.nanmedian(tips)) - FINGERTIP_ABOVE_TABLE
    hands = np.concatenate([centres[f"{s}_hand"][:window, 2] for s in "lr"])
    return float(np.nanmedian(hands)) - HAND_ABOVE_TABLE


def _rest_point(points: Array, rate_hz: float) -> Array:
    return np.nanmedian(points[: _rest_frames(rate_hz)], axis=0)


def _resting_hands_midpoint(centres: JointCentres) -> Array:
    """Between the palm centres at rest, before the reach (recorded frame)."""
    return 0.5 * sum(_rest_point(centres[f"{s}_hand"], centres.rate_hz) for s in "lr")


def station_placement(centres: JointCentres) -> Placement:
    """Hands' rest position onto the worker's rest line, the table onto the table top."""
    rotated = RECORDED_TO_CELL @ _resting_hands_midpoint(centres)
    target = np.array([REST_HAND_X, STATION_XY[1], 0.0])
    offset = target - rotated
    offset[2] = -estimate_table_z(centres)
    return Placement(offset)


def snap_to_region(placement: Placement, point_cell: Array, centres: JointCentres) -> Placement:
    """Shift horizontally so ``point_cell`` (placed) lands on the nearest box centre.

    The shift towards the robot is limited so the resting hands (their fingertips where
    known) stay behind the near row of boxes.
    """
    nearest = REGION_CENTRES[np.argmin(np.linalg.norm(REGION_CENTRES - point_cell[:2], axis=1))]
    delta = np.clip(nearest - point_cell[:2], -MAX_SNAP_M, MAX_SNAP_M)
    parts = [centres[f"{side}_{part}"] for side in "lr" for part in ("fingertip", "hand")]
    rests = [_rest_point(points, centres.rate_hz) for points in parts]
    rest_x = min(placement.apply(r)[0] for r in rests if np.isfinite(r).all())
    delta[0] = max(delta[0], SHARED_AREA_X[1] + REST_CLEARANCE - rest_x)
    return placement.shifted([delta[0], delta[1], 0.0])


# --- Replay ------------------------------------------------------------------------------
def measured_dimensions(centres: JointCentres) -> BodyDimensions:
    """Segment lengths of the subject (medians over the trial), radii scaled by arm length."""
    lengths = {k: [] for k in ("upper_arm", "forearm", "hand")}
    for side in "lr":
        for k, v in centres.segment_lengths(side).items():
            lengths[k].append(np.nanmedian(v))
    upper, fore, hand = (float(np.nanmean(lengths[k])) for k in ("upper_arm", "forearm", "hand"))
    width = float(
        np.nanmedian(np.linalg.norm(centres["r_shoulder"] - centres["l_shoulder"], axis=1))
    )
    base = BodyDimensions().scaled((upper + fore) / DEFAULT_ARM)
    return replace(
        base, shoulder_width=width, upper_arm_length=upper, forearm_length=fore, hand_length=hand
    )


class MocapReplay:
    """A recorded trial as a motion source with the same interface as ``Worker``.

    ``placement`` defaults to ``station_placement`` plus, for F/A reaches with
    ``snap=True``, ``snap_to_region``. ``calibration`` defaults to the subject's static trial
    found next to the trial's file. ``mirrored`` replays the default placement in a mirror
    (`Placement.mirrored`): the reach of the other hand to the other side; the keypoints keep
    their recorded names, so ``hand`` is still the moving hand's keypoint. ``scale`` replays
    a person that much larger (or smaller), scaled about the resting hands' midpoint;
    ``yaw_deg`` one standing turned that much (anticlockwise seen from above) about the
    vertical through the midpoint of the shoulders at rest.
    """

    def __init__(
        self,
        trial: MocapTrial,
        placement: Placement | None = None,
        *,
        calibration: SubjectCalibration | None = None,
        max_gap_s: float = MAX_GAP_S,
        snap: bool = True,
        mirrored: bool = False,
        scale: float = 1.0,
        yaw_deg: float = 0.0,
    ) -> None:
        if trial.side not in SIDES:
            raise ValueError(f"{trial.info.name}: a replay needs a task trial with a side")
        self.trial = trial
        self.calibration = calibration or _default_calibration(trial)
        filled, report = fill_gaps(trial, self.calibration.shapes, max_gap_s)
        centres = joint_centres(filled, self.calibration)
        points = {
            k: interpolate_gaps(v, trial.rate_hz, max_gap_s)[0] for k, v in centres.points.items()
        }
        self.centres = JointCentres(points, trial.rate_hz)
        self.gap_report = replace(report, joints_missing=self.centres.missing())
        self.hand: str = SIDES[trial.side]
        prefix = trial.side.lower()
        self.timing = detect_reach(self.centres[f"{prefix}_hand"], trial.rate_hz)

        palm = self.centres[f"{prefix}_hand"][self.timing.end]
        tip = self.centres[f"{prefix}_fingertip"][self.timing.end]
        if np.isnan(tip).any():
            tip = palm
        if placement is None:
            placement = station_placement(self.centres)
            if snap and trial.task in ("F", "A"):
                grip = placement.apply(0.5 * (palm + tip))
                placement = snap_to_region(placement, grip, self.centres)
            if mirrored:
                placement = placement.mirrored()
        self.placement = placement
        self.target = placement.apply(tip)
        recorded = synthesize_pose_frames(self.centres, self.calibration)
        # What gap filling left (trial ends, long gaps) is bridged so every frame is a pose.
        self.poses = _bridge_nan(placement.apply(recorded))
        self.dims = measured_dimensions(self.centres)
        if scale != 1.0:
            self._rescale(scale)
        if yaw_deg != 0.0:
            self._turn(yaw_deg)
        region = region_of(self.target) if trial.task in ("F", "A") else -1
        self.truth = ReachTruth(
            region, self.timing.start / trial.rate_hz, self.timing.end / trial.rate_hz, self.hand
        )

    def _rescale(self, scale: float) -> None:
        """A geometrically similar person: every pose scaled about the midpoint of the
        resting hands, so they still rest on the table."""
        centre = self.placement.apply(_resting_hands_midpoint(self.centres))
        self.poses = centre + scale * (self.poses - centre)
        self.target = centre + scale * (self.target - centre)
        self.dims = self.dims.scaled(scale)

    def _turn(self, yaw_deg: float) -> None:
        """The same person standing turned: every pose rotated about the vertical through
        the midpoint of the shoulders at rest."""
        rest = 0.5 * sum(_rest_point(self.centres[f"{side}_shoulder"], self.rate_hz)
                         for side in "lr")  # fmt: skip
        if not np.isfinite(rest).all():
            rest = _resting_hands_midpoint(self.centres)
        centre = self.placement.apply(rest) * np.array([1.0, 1.0, 0.0])
        c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
        turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.poses = (self.poses - centre) @ turn.T + centre
        self.target = (self.target - centre) @ turn.T + centre

    @property
    def rate_hz(self) -> float:
        return self.trial.rate_hz

    @property
    def duration(self) -> float:
        return self.trial.duration_s

    def present_at(self, t: float) -> bool:
        return 0.0 <= t <= self.duration

    def pose_at(self, t: float) -> BodyPose:
        """Pose at ``t`` seconds from the trial start, linear between frames, clamped."""
        x = float(np.clip(t, 0.0, self.duration)) * self.rate_hz
        i = min(int(np.floor(x)), len(self.poses) - 1)
        j = min(i + 1, len(self.poses) - 1)
        u = x - i
        return BodyPose((1.0 - u) * self.poses[i] + u * self.poses[j])

    def truth_at(self, t: float) -> ReachTruth:
        """The reach while it is under way, for reaches to a box (F/A); otherwise no reach."""
        if self.truth.region >= 0 and self.truth.start_s <= t <= self.truth.end_s:
            return self.truth
        return NO_REACH


def _default_calibration(trial: MocapTrial) -> SubjectCalibration:
    static = find_static(trial)
    if static is not None:
        return SubjectCalibration.load(static)
    logger.warning("%s: no static trial found; calibrating from the trial", trial.info.name)
    return SubjectCalibration.from_trial(trial)
