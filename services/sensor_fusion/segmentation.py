"""Depth segmentation of one camera: background model, background subtraction, cell points.

Consumes depth frames as the cameras publish them (uint16 millimetres, 0 = no reading), the
camera's intrinsics (`common.messages.CameraInfo` or anything with the same fields) and its
pose in the cell frame. Produces:

- `BackgroundModel`: per-pixel statistics of an empty cell, fitted from the first N frames
  (where the robot hid the background, its surface stands in for it, `hidden`, until the
  robot moves off and `learn` takes what it uncovered), and saved to / loaded from an
  ``.npz`` file so a restarted service does not need an empty cell again;
- `foreground_mask`: the pixels closer to the camera than the background (F-PREMO eq. 11);
- `pixels_to_cell_points`: those pixels as (N, 3) float32 points in the cell frame;
- `voxel_downsample`: one point per occupied voxel; `in_voxels_of`: which points share a
  voxel with others.

Pure numpy/opencv and the compiled loops of `voxel_kernels`: no I/O besides `save`/`load`,
no clock, no zenoh.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.camera import CameraIntrinsics
from services.sensor_fusion import voxel_kernels

FORMAT_NAME = "hrc-background-model"
FORMAT_VERSION = 2  # 2: the pixels the robot hid (version 1 took the robot for background)
DEFAULT_EPS_BS_M = 0.03
DEFAULT_NOISE_K = 4.0
DEFAULT_MIN_VALID_FRACTION = 0.5
DEFAULT_NEIGHBOURHOOD_PX = 1
DEFAULT_HOLE_FILL_PX = 4
# Kinect-class ToF/structured-light noise, sigma(z) = a + b z^2: a per-pixel spread measured on
# a handful of frames underestimates the true spread, so it is never trusted below this.
DEFAULT_NOISE_FLOOR_M = (0.0015, 0.0015)
MAD_TO_SIGMA = 1.4826  # the MAD of a Gaussian is 0.6745 sigma
UINT16_MAX = np.iinfo(np.uint16).max
_NOISE_BIN_MM = 250.0  # depth bins of a camera's typical noise (typical_noise_mm)
_FEW_SAMPLES = 10  # fewer readings of a pixel than this tell too little of its spread
UNSEEN_STRIDE_PX = 4  # the unseen share on a sparse grid: within a percent, a tenth the cost
_KEY_BITS = 21  # three signed voxel indices packed into one int64 sort key
_KEY_HALF = 1 << (_KEY_BITS - 1)

F32 = NDArray[np.float32]
U16 = NDArray[np.uint16]
BoolArray = NDArray[np.bool_]


# ---------------------------------------------------------------------------------------------
# Background model
# ---------------------------------------------------------------------------------------------


@dataclass(eq=False)
class BackgroundModel:
    """Per-pixel statistics of the empty cell for one depth camera.

    `median_mm`: median of the valid readings (NaN where a pixel never had one);
    `noise_mm`: robust spread of those readings (MAD scaled to sigma), floored by the
    depth-dependent sensor sigma; `valid_fraction`: share of fit frames with a reading.
    Pixels valid in fewer than `min_valid_fraction` of the frames are unreliable: their own
    statistics rest on too few samples, so they borrow their neighbours' (see `reference_mm`).
    `hidden`: pixels that showed the robot in every fit frame (and those along its outline
    that had no reading). The robot is no background: a person behind where it stood would
    be unseen once it left. Its surface stands in for the background there, and a reading
    beyond it as well as one nearer is foreground (`beyond_mm`): the robot has moved off, and
    what it uncovered is not known until `learn` takes it. `learned`: the hidden pixels whose
    background was learned. A reading beyond that is still foreground, and is learned in
    its turn: what stood there when it was learned (a part on the feeder) may have gone, and
    nobody may hide behind where it was.
    """

    camera_id: str
    median_mm: F32
    noise_mm: F32
    valid_fraction: F32
    min_valid_fraction: float = DEFAULT_MIN_VALID_FRACTION
    neighbourhood_px: int = DEFAULT_NEIGHBOURHOOD_PX
    hole_fill_px: int = DEFAULT_HOLE_FILL_PX
    max_range_mm: int = UINT16_MAX
    hidden: BoolArray | None = None
    learned: BoolArray | None = None
    # The typical noise by depth (bin centres, noise), of the fit's known pixels: what a
    # learned pixel's few readings cannot tell. Made once, and kept by the models learned.
    noise_by_depth: tuple[NDArray, NDArray] | None = field(default=None, repr=False)
    reference_mm: F32 = field(init=False, repr=False)
    reference_noise_mm: F32 = field(init=False, repr=False)
    hides_any: bool = field(init=False, repr=False)  # any pixel hidden
    _limits: dict[tuple[float, float], U16] = field(init=False, default_factory=dict, repr=False)
    _far_limits: dict[tuple[float, float], tuple[U16, BoolArray]] = field(
        init=False, default_factory=dict, repr=False
    )
    _beyond: dict[tuple[float, float], U16] = field(init=False, default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        for name in ("median_mm", "noise_mm", "valid_fraction"):
            # Read-only copies: the cached limits would silently go stale if these changed.
            array = np.array(getattr(self, name), dtype=np.float32)
            array.setflags(write=False)
            setattr(self, name, array)
        shapes = {self.median_mm.shape, self.noise_mm.shape, self.valid_fraction.shape}
        if len(shapes) != 1 or self.median_mm.ndim != 2:
            raise ValueError(f"BackgroundModel {self.camera_id}: arrays must share one 2-D shape")
        for name in ("hidden", "learned"):
            given = getattr(self, name)
            mask = np.zeros(self.shape, bool) if given is None else np.array(given, bool)
            if mask.shape != self.shape:
                raise ValueError(f"BackgroundModel {self.camera_id}: {name} must be {self.shape}")
            mask.setflags(write=False)
            setattr(self, name, mask)
        hidden = self.hidden
        self.reference_mm, self.reference_noise_mm = _reference(
            self.median_mm, self.noise_mm, self.reliable, self.neighbourhood_px, self.hole_fill_px
        )
        self.hides_any = bool(hidden.any())

    @property
    def shape(self) -> tuple[int, int]:
        return self.median_mm.shape  # type: ignore[return-value]

    @property
    def reliable(self) -> BoolArray:
        return self.valid_fraction >= self.min_valid_fraction

    @classmethod
    def fit(
        cls,
        frames: ArrayLike,
        camera_id: str,
        *,
        min_valid_fraction: float = DEFAULT_MIN_VALID_FRACTION,
        neighbourhood_px: int = DEFAULT_NEIGHBOURHOOD_PX,
        hole_fill_px: int = DEFAULT_HOLE_FILL_PX,
        noise_floor_m: tuple[float, float] = DEFAULT_NOISE_FLOOR_M,
        max_range_m: float | None = None,
        robot_pixels: ArrayLike | None = None,
    ) -> BackgroundModel:
        """Fit from depth frames (N, H, W) or a sequence of (H, W) uint16 mm of an empty cell;
        `robot_pixels` (N, H, W) marks each frame's pixels that show the robot, left out."""
        stack = _as_frame_stack(frames)
        showing = stack > 0
        robot = np.zeros(stack.shape, bool) if robot_pixels is None else np.asarray(robot_pixels)
        if robot.shape != stack.shape:
            raise ValueError(f"BackgroundModel.fit: robot_pixels {robot.shape} for frames "
                             f"{stack.shape}")  # fmt: skip
        free = showing & ~robot
        seen_free = free.any(axis=0)
        # Where the robot hid the background in every frame, its own surface stands in.
        valid = np.where(seen_free, free, showing)
        readings = np.where(valid, stack.astype(np.float32), np.float32(np.nan))
        with warnings.catch_warnings():
            # Never-valid pixels are expected (holes, out of range): NaN is their answer.
            warnings.simplefilter("ignore", RuntimeWarning)
            median = np.nanmedian(readings, axis=0).astype(np.float32)
            mad = np.nanmedian(np.abs(readings - median), axis=0).astype(np.float32)
        floor = _noise_floor_mm(median, noise_floor_m)
        noise = np.fmax(np.nan_to_num(mad * MAD_TO_SIGMA, nan=0.0), floor).astype(np.float32)
        # A pixel the robot hid in most frames has too few readings to tell its spread.
        samples = valid.sum(axis=0)
        known = samples >= _FEW_SAMPLES
        table = _noise_table(median[known], noise[known])
        few = (samples > 0) & ~known
        noise[few] = np.fmax(noise[few], _typical_noise_mm(table, median[few]))
        max_range_mm = UINT16_MAX if max_range_m is None else round(max_range_m * 1000.0)
        hidden = (showing & robot).any(axis=0) & ~seen_free
        # The pixels along the robot's outline that had no reading (its edges scatter the
        # light) are as unknown: the hole filling gives them the robot's depth.
        silent = ~showing.any(axis=0)
        near = _max_filter(hidden.astype(np.float32), max(hole_fill_px, neighbourhood_px))
        hidden |= silent & (near > 0)
        return cls(
            camera_id, median, noise, valid.mean(axis=0, dtype=np.float32),
            min_valid_fraction, neighbourhood_px, hole_fill_px, min(max_range_mm, UINT16_MAX),
            hidden, None, table,
        )  # fmt: skip

    def learn(self, pixels: ArrayLike, readings_mm: ArrayLike) -> BackgroundModel:
        """This model with hidden pixels (flat indices, P) given their background from
        readings (K, P) of each, taken with the robot moved off it and nobody near."""
        flat = np.asarray(pixels, dtype=np.int64).reshape(-1)
        if not self.hidden.reshape(-1)[flat].all():
            raise ValueError("BackgroundModel.learn: only a hidden pixel's background is learned")
        readings = np.asarray(readings_mm, dtype=np.float32)
        if readings.ndim != 2 or readings.shape[1] != len(flat) or not (readings > 0).all():
            raise ValueError("BackgroundModel.learn: readings (K, P), each > 0 mm")
        depth = np.median(readings, axis=0)
        spread = np.median(np.abs(readings - depth), axis=0) * MAD_TO_SIGMA
        median, noise = self.median_mm.copy(), self.noise_mm.copy()
        valid, learned = self.valid_fraction.copy(), self.learned.copy()
        median.reshape(-1)[flat] = depth
        # A few readings tell little of a pixel's spread: never less than the fit's at that
        # depth (a stereo camera's grows with the square of the depth).
        noise.reshape(-1)[flat] = np.fmax(spread, self.typical_noise_mm(depth))
        valid.reshape(-1)[flat] = 1.0
        learned.reshape(-1)[flat] = True
        return BackgroundModel(
            self.camera_id, median, noise, valid, self.min_valid_fraction,
            self.neighbourhood_px, self.hole_fill_px, self.max_range_mm, self.hidden, learned,
            self.noise_by_depth,
        )  # fmt: skip

    @property
    def unlearned(self) -> BoolArray:
        """The hidden pixels whose background has not been learned yet."""
        return self.hidden & ~self.learned

    def typical_noise_mm(self, depth_mm: ArrayLike) -> F32:
        """The median noise of the fit's known pixels of about each depth (250 mm bins)."""
        if self.noise_by_depth is None:
            known = self.reliable & np.isfinite(self.median_mm) & ~self.hidden
            self.noise_by_depth = _noise_table(self.median_mm[known], self.noise_mm[known])
        return _typical_noise_mm(self.noise_by_depth, depth_mm)

    def beyond_mm(self, eps_bs_m: float, noise_k: float) -> U16:
        """Per-pixel depth (mm) beyond which a reading is foreground too: at the hidden
        pixels, the robot's surface of the fit plus the margin; elsewhere none."""
        key = (float(eps_bs_m), float(noise_k))
        beyond = self._beyond.get(key)
        if beyond is None:
            margin = np.fmax(np.float32(eps_bs_m * 1000.0), np.float32(noise_k) *
                             self.reference_noise_mm)  # fmt: skip
            # The furthest surface within a pixel or so: along the robot's outline (its base,
            # which never moves) the edge wanders by a pixel, and shows what is beside it.
            far = np.where(np.isfinite(self.reference_mm), self.reference_mm + margin, 0.0)
            far = _max_filter(far.astype(np.float32), self.neighbourhood_px)
            beyond = np.where(self.hidden, np.clip(np.ceil(far), 0, UINT16_MAX), UINT16_MAX)
            beyond = beyond.astype(np.uint16)
            beyond.setflags(write=False)
            self._beyond[key] = beyond
        return beyond

    def limit_mm(self, eps_bs_m: float, noise_k: float) -> U16:
        """Per-pixel depth (mm) below which a reading is foreground, cached per threshold."""
        key = (float(eps_bs_m), float(noise_k))
        limit = self._limits.get(key)
        if limit is None:
            limit = _limit_mm(self.reference_mm, self.reference_noise_mm, key, self.max_range_mm)
            self._limits[key] = limit
        return limit

    def far_limit_mm(self, eps_bs_m: float, noise_k: float) -> tuple[U16, BoolArray]:
        """On the unseen-share grid: the depth (mm) a reading beyond which no longer shows
        the background, and the reliable pixels it applies to; cached per threshold."""
        key = (float(eps_bs_m), float(noise_k))
        cached = self._far_limits.get(key)
        if cached is None:
            grid = (slice(None, None, UNSEEN_STRIDE_PX),) * 2
            median, noise = self.median_mm[grid], self.noise_mm[grid]
            margin = np.fmax(np.float32(eps_bs_m * 1000.0), np.float32(noise_k) * noise)
            # Where the robot stood at the fit, a reading beyond is the robot gone, not a
            # camera gone blind.
            seen = self.reliable[grid] & np.isfinite(median) & ~self.hidden[grid]
            far = np.clip(np.nan_to_num(np.ceil(median + margin), nan=UINT16_MAX), 0, UINT16_MAX)
            cached = (far.astype(np.uint16), seen)
            self._far_limits[key] = cached
        return cached

    def save(self, path: str | Path) -> None:
        """Write the model as an ``.npz`` with a versioned JSON header. Not compressed: the
        service saves what it learns as often as every 10 s, and compressing a 640x480
        model cost about 0.13 s of a core against 1.5 ms (4 MB on disk against 0.3 to 0.6)."""
        header = {
            "format": FORMAT_NAME, "version": FORMAT_VERSION, "camera": self.camera_id,
            "shape": list(self.shape), "min_valid_fraction": self.min_valid_fraction,
            "neighbourhood_px": self.neighbourhood_px, "hole_fill_px": self.hole_fill_px,
            "max_range_mm": self.max_range_mm,
        }  # fmt: skip
        # Written beside and renamed into place: a crash mid-write leaves the old file or
        # none, never a truncated one. A file object keeps the exact path (np.savez would
        # append ".npz" to a bare name).
        path = Path(path)
        partial = path.with_name(path.name + ".partial")
        with open(partial, "wb") as out:
            np.savez(
                out, header=np.array(json.dumps(header)), median_mm=self.median_mm,
                noise_mm=self.noise_mm, valid_fraction=self.valid_fraction, hidden=self.hidden,
                learned=self.learned,
            )  # fmt: skip
        os.replace(partial, path)

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        camera_id: str | None = None,
        shape: tuple[int, int] | None = None,
    ) -> BackgroundModel:
        """Read a saved model; ValueError when it is not one, or is for another camera/shape."""
        with np.load(path, allow_pickle=False) as data:
            header = _read_header(data, path)
            _check_header(header, path, camera_id, shape)
            missing = [k for k in (*_ARRAYS, "hidden", "learned") if k not in data.files]
            if missing:
                raise ValueError(f"background file {path}: incomplete (missing {missing})")
            arrays = {k: data[k].astype(np.float32) for k in _ARRAYS}
            hidden, learned = data["hidden"].astype(bool), data["learned"].astype(bool)
        try:
            camera = str(header["camera"])
            settings = (
                float(header["min_valid_fraction"]), int(header["neighbourhood_px"]),
                int(header["hole_fill_px"]), int(header["max_range_mm"]),
            )  # fmt: skip
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"background file {path}: incomplete header ({error!r})") from error
        model = cls(
            camera, arrays["median_mm"], arrays["noise_mm"],
            arrays["valid_fraction"], *settings, hidden, learned,
        )  # fmt: skip
        if model.shape != tuple(header["shape"]):
            raise ValueError(f"background file {path}: arrays do not match the header's shape")
        return model


_ARRAYS = ("median_mm", "noise_mm", "valid_fraction")


def _as_frame_stack(frames: ArrayLike) -> U16:
    stack = np.asarray(frames)
    if stack.ndim == 2:
        stack = stack[None]
    if stack.ndim != 3 or stack.shape[0] == 0:
        raise ValueError("BackgroundModel.fit: need one or more (H, W) depth frames")
    if stack.dtype != np.uint16:
        raise ValueError(f"BackgroundModel.fit: depth must be uint16 mm, got {stack.dtype}")
    return stack


def _noise_table(known_mm: F32, known_noise_mm: F32) -> tuple[NDArray, NDArray]:
    """(depth bin centres, median noise) of the known pixels, 250 mm bins."""
    if len(known_mm) == 0:
        return np.zeros(0), np.zeros(0)
    bins = (known_mm // _NOISE_BIN_MM).astype(np.int64)
    order = np.argsort(bins, kind="stable")
    bins, noise = bins[order], known_noise_mm[order]
    edges = np.flatnonzero(np.diff(bins)) + 1
    centres = (bins[np.r_[0, edges]] + 0.5) * _NOISE_BIN_MM
    return centres, np.array([float(np.median(part)) for part in np.split(noise, edges)])


def _typical_noise_mm(table: tuple[NDArray, NDArray], depth_mm: ArrayLike) -> F32:
    """The noise of the table at each depth, never under the floor."""
    depth = np.asarray(depth_mm, dtype=np.float32)
    floor = _noise_floor_mm(depth, DEFAULT_NOISE_FLOOR_M)
    centres, typical = table
    if len(centres) == 0:
        return floor
    return np.fmax(np.interp(depth, centres, typical), floor).astype(np.float32)


def _noise_floor_mm(depth_mm: F32, noise_floor_m: tuple[float, float]) -> F32:
    z = np.nan_to_num(depth_mm, nan=0.0) * 1e-3
    const_m, quad_per_m = noise_floor_m
    return ((const_m + quad_per_m * z * z) * 1000.0).astype(np.float32)


def _reference(
    median_mm: F32, noise_mm: F32, reliable: BoolArray, radius: int, hole_fill: int
) -> tuple[F32, F32]:
    """The depth each pixel is compared with, and its noise, robust to edges and holes.

    The reference is the nearest reliable background depth within `radius` pixels: at a depth
    edge the sensor's mixed pixels and sub-pixel jitter move the edge by a pixel from frame to
    frame, which would otherwise read as "closer than the background". An unreliable pixel
    takes the nearest of its own median and that neighbourhood value, so a flickering hole is
    judged against the surface around it; a pixel with nothing in that neighbourhood looks
    `hole_fill` pixels further, because hole borders of real sensors wander by a few pixels.
    +inf marks a pixel with no background at all.
    """
    near = _min_filter(np.where(reliable, median_mm, np.inf).astype(np.float32), radius)
    spread = _max_filter(np.where(reliable, noise_mm, 0.0).astype(np.float32), radius)
    own = np.where(np.isnan(median_mm), np.inf, median_mm)
    reference = np.where(reliable, near, np.fmin(near, own)).astype(np.float32)
    unknown = np.isinf(reference)
    if hole_fill > 0 and unknown.any():
        wide = _min_filter(np.where(unknown, np.inf, reference).astype(np.float32), hole_fill)
        reference[unknown] = wide[unknown]
        spread[unknown] = _max_filter(spread, hole_fill)[unknown]
    noise = np.fmax(spread, np.nan_to_num(noise_mm, nan=0.0)).astype(np.float32)
    return reference, noise


def _min_filter(image: F32, radius: int) -> F32:
    if radius <= 0:
        return image
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.erode(image, kernel, borderType=cv2.BORDER_REPLICATE)


def _max_filter(image: F32, radius: int) -> F32:
    if radius <= 0:
        return image
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(image, kernel, borderType=cv2.BORDER_REPLICATE)


def _limit_mm(
    reference_mm: F32, noise_mm: F32, threshold: tuple[float, float], max_range_mm: int
) -> U16:
    """Readings d (mm, > 0) with d < limit are foreground: reference - d >= max(eps, k sigma)."""
    eps_bs_m, noise_k = threshold
    margin = np.fmax(np.float32(eps_bs_m * 1000.0), np.float32(noise_k) * noise_mm)
    known = np.isfinite(reference_mm)
    limit = np.where(known, np.floor(reference_mm - margin) + 1.0, max_range_mm + 1.0)
    limited = np.clip(limit, 0.0, float(UINT16_MAX)).astype(np.uint16)
    limited.setflags(write=False)
    return limited


def _read_header(data: np.lib.npyio.NpzFile, path: str | Path) -> dict:
    if "header" not in data.files:
        raise ValueError(f"background file {path}: not a background model (no header)")
    try:
        header = json.loads(str(data["header"]))
    except json.JSONDecodeError as error:
        raise ValueError(f"background file {path}: unreadable header ({error})") from error
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise ValueError(f"background file {path}: not a background model")
    return header


def _check_header(
    header: dict, path: str | Path, camera_id: str | None, shape: tuple[int, int] | None
) -> None:
    if header.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"background file {path}: format version {header.get('version')}, "
            f"this code reads version {FORMAT_VERSION}"
        )
    if camera_id is not None and header.get("camera") != camera_id:
        raise ValueError(
            f"background file {path} is for camera {header.get('camera')!r}, not {camera_id!r}"
        )
    if shape is not None and tuple(header.get("shape", ())) != tuple(shape):
        raise ValueError(
            f"background file {path} has shape {tuple(header.get('shape', ()))}, "
            f"frames are {tuple(shape)}"
        )


# ---------------------------------------------------------------------------------------------
# Per-frame work
# ---------------------------------------------------------------------------------------------


def foreground_mask(
    depth_mm: U16,
    background: BackgroundModel,
    eps_bs_m: float = DEFAULT_EPS_BS_M,
    *,
    noise_k: float = DEFAULT_NOISE_K,
) -> BoolArray:
    """F-PREMO eq. 11: valid pixels closer than the background by max(eps_bs, k * sigma);
    at the pixels the robot hid at the fit, also those beyond it by as much (`beyond_mm`).

    A reading of 0 (no reading) is never foreground. Where the background has no depth at all
    (never valid in or around the pixel during the fit, e.g. beyond range or a black surface),
    any valid reading within the camera's range is foreground: something appeared where there
    was nothing, and for a safety cell a missed person costs more than a false alarm.
    """
    depth = _frame_of(depth_mm, background, "foreground_mask")
    mask = depth < background.limit_mm(eps_bs_m, noise_k)
    if background.hides_any:
        mask |= depth > background.beyond_mm(eps_bs_m, noise_k)
    mask &= depth != 0
    return mask


def unseen_background_fraction(
    depth_mm: U16,
    background: BackgroundModel,
    eps_bs_m: float = DEFAULT_EPS_BS_M,
    *,
    noise_k: float = DEFAULT_NOISE_K,
) -> float:
    """The share of the background's reliable pixels a frame no longer shows: no reading, or
    a reading beyond the background by more than the foreground margin. Someone in the cell
    only ever hides the background (nearer); a camera gone blind (emitter off, lens covered,
    a driver fault) or reading in another unit shows no foreground at all, an empty cell.
    Taken on every `UNSEEN_STRIDE_PX`-th row and column."""
    depth = _frame_of(depth_mm, background, "unseen_background_fraction")
    far, seen = background.far_limit_mm(eps_bs_m, noise_k)
    total = int(np.count_nonzero(seen))
    if total == 0:
        return 0.0
    sample = depth[::UNSEEN_STRIDE_PX, ::UNSEEN_STRIDE_PX]
    # uint16 arithmetic: a reading of 0 wraps to the largest value, so one comparison
    # catches both "no reading" and "beyond the background".
    unseen = (sample - np.uint16(1)) >= far
    return float(np.count_nonzero(unseen & seen)) / total


def _frame_of(depth_mm: U16, background: BackgroundModel, what: str) -> U16:
    depth = np.asarray(depth_mm)
    if depth.dtype != np.uint16 or depth.shape != background.shape:
        raise ValueError(
            f"{what}: expected uint16 {background.shape} depth for camera "
            f"{background.camera_id!r}, got {depth.dtype} {depth.shape}"
        )
    return depth


def pixels_to_cell_points(
    depth_mm: U16,
    mask: BoolArray,
    intrinsics: CameraIntrinsics,
    pose_cell_from_camera: ArrayLike,
) -> F32:
    """The masked pixels with a reading as (N, 3) float32 points in the cell frame."""
    depth = np.asarray(depth_mm)
    if depth.shape != intrinsics.shape or np.shape(mask) != intrinsics.shape:
        raise ValueError(
            f"pixels_to_cell_points: depth {depth.shape} / mask {np.shape(mask)} do not match "
            f"intrinsics {intrinsics.shape}"
        )
    # Flat indices: np.nonzero on a 2-D mask costs ten times more than on its flat view.
    flat = np.flatnonzero(mask)
    flat = flat[depth.reshape(-1)[flat] != 0]
    return points_of_pixels(depth, flat, intrinsics, pose_cell_from_camera)


def points_of_pixels(
    depth_mm: U16,
    pixels: NDArray[np.intp],
    intrinsics: CameraIntrinsics,
    pose_cell_from_camera: ArrayLike,
) -> F32:
    """The pixels (flat indices, each with a reading) as (N, 3) float32 cell points."""
    depth = np.asarray(depth_mm)
    flat = np.asarray(pixels)
    readings = depth.reshape(-1)[flat]
    rows, cols = np.divmod(flat, intrinsics.width)
    z = readings.astype(np.float32) * np.float32(1e-3)
    rx, ry = intrinsics.ray_factors()
    camera_points = np.empty((len(z), 3), dtype=np.float32)
    np.multiply(rx[cols], z, out=camera_points[:, 0])
    np.multiply(ry[rows], z, out=camera_points[:, 1])
    camera_points[:, 2] = z
    pose = np.asarray(pose_cell_from_camera, dtype=np.float32)
    points = camera_points @ pose[:3, :3].T
    points += pose[:3, 3]
    return points


# Up to this many voxels per point in the points' bounding box, per-voxel sums go through
# a dense index (no sort or hash); a sparse cloud spread over the cell (the grid then costs
# more than the hash) takes the other path. The whole cell's foreground with the robot on
# its task (80,000 points over 850,000 voxels of 2 cm) takes 0.9 to 1.2 ms dense at 16,
# against 1.6 to 1.9 ms by the hash (the bound was 8).
_DENSE_BINS_PER_POINT = 16


def _dense_voxel_means(columns: NDArray, cells: NDArray, extent: NDArray) -> F32:
    """Voxel means by bincount; voxels in (i, j, k) order, as the sorted path gives them."""
    index = (cells[0] * extent[1] + cells[1]) * extent[2] + cells[2]
    size = int(np.prod(extent))
    counts = np.bincount(index, minlength=size)
    occupied = np.flatnonzero(counts)
    out = np.empty((len(occupied), 3), dtype=np.float32)
    for axis in range(3):
        sums = np.bincount(index, weights=columns[axis], minlength=size)
        out[:, axis] = sums[occupied] / counts[occupied]
    return out


def voxel_keys(cells: NDArray[np.int64]) -> NDArray[np.int64]:
    """One int64 per voxel (3, N) of indices, ordered as the (i, j, k) rows are; ValueError
    if an index lies outside +-2**20."""
    if not np.all(np.abs(cells) < _KEY_HALF):
        raise ValueError("points too far from the origin for this voxel size")
    shifted = cells + _KEY_HALF
    return (shifted[0] << (2 * _KEY_BITS)) | (shifted[1] << _KEY_BITS) | shifted[2]


def voxel_downsample(points: ArrayLike, voxel_m: float, *, compiled: bool = True) -> F32:
    """One point per occupied voxel of edge `voxel_m`: the mean of its points, (M, 3) float32.

    Voxel (i, j, k) holds the points with floor(p / voxel_m) = (i, j, k); the output is sorted
    by (i, j, k), so equal inputs give equal outputs. Voxel indices must lie within +-2**20
    (a kilometre at 1 mm voxels), else ValueError. `compiled=False` does it all with NumPy
    instead of `voxel_kernels`: the reference the compiled loops are bit-identical to.
    """
    if voxel_m <= 0:
        raise ValueError("voxel_downsample: voxel_m must be positive")
    p = _as_rows(points)
    if len(p) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    cells, low, extent = _voxel_cells(p, voxel_m, compiled)
    dense = int(np.prod(extent)) <= _DENSE_BINS_PER_POINT * max(len(p), 4096)
    if compiled and dense:
        return voxel_kernels.dense_voxel_means(p, cells, low, extent)
    if compiled:
        return voxel_kernels.sparse_voxel_means(p, cells, _KEY_BITS, _KEY_HALF)
    # (3, N) rows: every reduction below then runs over contiguous memory, several times faster.
    columns = np.ascontiguousarray(p.T, dtype=np.float64)
    if dense:
        return _dense_voxel_means(columns, cells - low[:, None], extent)
    keys = voxel_keys(cells)
    # One sort and segment sums: a third of the cost of np.unique(return_inverse=True).
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    sums = np.add.reduceat(columns[:, order], starts, axis=1)
    counts = np.diff(np.r_[starts, len(sorted_keys)])
    return np.ascontiguousarray((sums / counts).T, dtype=np.float32)


_GRID_MAX_VOXELS = 1 << 24  # in_voxels_of's grid: 16 MB at most


def in_voxels_of(points: ArrayLike, others: ArrayLike, voxel_m: float) -> NDArray[np.bool_]:
    """Whether each of `points` lies in a voxel that holds one of `others` (voxels as in
    `voxel_downsample`; ValueError for an index beyond +-2**20).

    A grid of one byte per voxel over the extent of `others` (up to `_GRID_MAX_VOXELS`, a
    cell of 5 x 5 x 3 m in 2 cm voxels), else a sorted membership test of voxel keys, which
    costs several times as much for the tens of thousands of points of a frame set."""
    if voxel_m <= 0:
        raise ValueError("in_voxels_of: voxel_m must be positive")
    p, o = _as_rows(points), _as_rows(others)
    if len(p) == 0 or len(o) == 0:
        return np.zeros(len(p), bool)
    cells, _, _ = _voxel_cells(p, voxel_m, True)
    held, low, extent = _voxel_cells(o, voxel_m, True)
    if int(np.prod(extent)) > _GRID_MAX_VOXELS:
        return np.isin(voxel_keys(cells), voxel_keys(held))
    grid = np.zeros(int(np.prod(extent)), bool)
    grid[_grid_index(held - low[:, None], extent)] = True
    offset = cells - low[:, None]
    inside = np.all((offset >= 0) & (offset < extent[:, None]), axis=0)
    found = np.zeros(len(p), bool)
    found[inside] = grid[_grid_index(offset[:, inside], extent)]
    return found


def _grid_index(offset: NDArray[np.int64], extent: NDArray[np.int64]) -> NDArray[np.int64]:
    """Flat (i, j, k) indices into a C-ordered grid of `extent`, of offsets (3, N) within it:
    np.ravel_multi_index's, a fifth less time on a frame set's points (it checks every index)."""
    return (offset[0] * extent[1] + offset[1]) * extent[2] + offset[2]


def _as_rows(points: ArrayLike) -> NDArray[np.floating]:
    """(N, 3) contiguous float32 or float64, as the compiled loops take points."""
    p = np.asarray(points)
    p = p.astype(np.float64) if p.dtype not in (np.float32, np.float64) else p
    return np.ascontiguousarray(p.reshape(-1, 3))


def _voxel_cells(
    points: NDArray, voxel_m: float, compiled: bool
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Voxel indices (3, N), their per-axis minimum and the extent of their grid."""
    if compiled:
        cells = np.empty((3, len(points)), dtype=np.int64)
        low, high = np.empty(3, dtype=np.int64), np.empty(3, dtype=np.int64)
        within = voxel_kernels.voxel_cells(points, float(voxel_m), float(_KEY_HALF),
                                           cells, low, high)  # fmt: skip
    else:
        cells = np.floor(points.T.astype(np.float64) / voxel_m).astype(np.int64)
        within = bool(np.all(np.abs(cells) < _KEY_HALF))
        low, high = cells.min(axis=1), cells.max(axis=1)
    if not within:
        raise ValueError("points too far from the origin for this voxel size (an index beyond "
                         "+-2**20)")  # fmt: skip
    return cells, low, high - low + 1
