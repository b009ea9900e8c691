"""The ACFR car-park log (Guivant & Nebot): raw laser scans with reflector intensity,
speed/steering, GPS, and 15 GPS-surveyed beacons.

A folder (``carpark/`` of the shared datasets) holds two MATLAB files:

* ``data_set.mat``: ``Laser`` (586×361, m) and ``Intensity`` (586×361, non-zero on a reflective
  beacon: multiples of 8192) for 361 beams at 0.5° over 0..180° (from the car's right to its
  left, 90° straight ahead); a beam without return reads 81.91 m. ``TimeLaser`` (586, s);
  ``Velocity`` (m/s, the encoder on the rear left wheel), ``Steering`` (rad) and ``Time_VS``
  (5001, s, 40 Hz); ``GPSLon``, ``GPSLat`` (m, local east and north) and ``TimeGPS`` (626, s).
  The merged event log ``Time``/``Sensor``/``Index`` repeats these times and is not read.
* ``beac_juan3.mat``: ``estbeac`` (15×2, m), the beacons surveyed with the GPS (about 2 cm), in
  the GPS's frame.

Every variable read is checked (present, shape, finite, times strictly increasing, ranges ≥ 0);
a problem raises a :class:`~submap_slam.datasets.parsing.DataFileError` naming the file and the
variable.

How the log becomes a :class:`CarparkDataset`:

* **Motion**: :class:`~submap_slam.models.AckermannLaserModel` (``control = [v_e, α]``), the
  pose being the laser's: the same car as :mod:`~submap_slam.datasets.victoria_park`, ``L = 2.83``
  m, ``H = 0.76`` m, the laser ``a = 3.78`` m ahead of the rear axle and ``b = 0.5`` m left of the
  centre line (the dataset's notes). Steps: every control sample holds until the next (zero-order
  hold, :mod:`~submap_slam.datasets.zero_order_hold`); every scan with detections ends a step.
  Pose 0 is ``[0, 0, 0]`` with zero covariance at the first control sample: the world frame is
  the laser's start pose (the GPS and the beacons are compared after an alignment).
* **Detections**: each scan goes through the extractor named by ``CarparkConfig.extractor``
  (:func:`~submap_slam.features.extract_reflectors` by default: the beacons are reflective poles;
  or :func:`~submap_slam.features.extract_poles`) at beam angles ``−π/2..π/2`` (0 ahead), giving
  range, bearing and diameter; ``landmark_id = UNKNOWN_ID``.
* **Lines**: when ``CarparkConfig.lines`` names a line extractor, each scan's line segments
  (sensor frame) are kept in ``CarparkDataset.scan_lines`` for plots (walls, parked cars).
* **Reference**: every GPS fix (``Dataset.reference``); the beacons in ``CarparkDataset.beacons``,
  scored by :func:`score_beacons`.

**Noise** (the log carries none): see ``docs/features.md`` for how the defaults were chosen.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import scipy.io
from pydantic import BaseModel, ConfigDict, Field

from ..features import (
    LINE_EXTRACTORS,
    LineConfig,
    LineFeatures,
    PoleConfig,
    ReflectorConfig,
    extract_poles,
    extract_reflectors,
)
from ..geometry import align_se2, transform_points
from ..models import AckermannLaserModel, RangeBearingSensor
from ..stream import UNKNOWN_ID, Dataset, Observations, PositionReference, Step
from .mat_files import mat_numeric, mat_variable, mat_vector, require_increasing
from .parsing import DataFileError
from .paths import find_data, require_dir, require_file, resolve_data_path
from .zero_order_hold import SAME_TIME, hold_steps, snap_times

__all__ = [
    "CarparkLog",
    "CarparkConfig",
    "CarparkDataset",
    "read_carpark",
    "to_dataset",
    "score_beacons",
    "carpark_kind",
    "LOG_FILE",
    "BEACON_FILE",
    "BEAMS",
    "BEAM_ANGLES",
]

LOG_FILE = "data_set.mat"
"""Scans, controls and GPS."""
BEACON_FILE = "beac_juan3.mat"
"""The surveyed beacons."""
BEAMS = 361
"""Beams per scan."""
BEAM_ANGLES = np.radians(0.5 * np.arange(BEAMS)) - 0.5 * math.pi
"""``(361,)`` rad, the beams in the project's convention (0 ahead, counter-clockwise positive)."""


@dataclass(frozen=True)
class CarparkLog:
    """The car-park files, parsed and checked (see the module docstring).

    Attributes:
        path: the folder.
        scan_times: ``(m,)`` s; ranges: ``(m, 361)`` m; intensity: ``(m, 361)``.
        control_times: ``(n,)`` s; controls: ``(n, 2)`` ``[v_e m/s, α rad]``.
        gps_times: ``(g,)`` s; gps_xy: ``(g, 2)`` m, local ``[east, north]``.
        beacons: ``(15, 2)`` m, GPS frame.
    """

    path: Path
    scan_times: np.ndarray
    ranges: np.ndarray
    intensity: np.ndarray
    control_times: np.ndarray
    controls: np.ndarray
    gps_times: np.ndarray
    gps_xy: np.ndarray
    beacons: np.ndarray


def _load_mat(path: Path) -> dict[str, Any]:
    require_file(path, "car-park MATLAB file")
    try:
        return scipy.io.loadmat(path)
    except (ValueError, TypeError, NotImplementedError, scipy.io.matlab.MatReadError) as err:
        raise DataFileError(path, None, f"not a MATLAB .mat file scipy can read ({err})") from None


def read_carpark(path: str | os.PathLike[str]) -> CarparkLog:
    """Read and check the car-park files in folder ``path`` (:data:`LOG_FILE`, :data:`BEACON_FILE`).

    Raises:
        FileNotFoundError: the folder or a file is missing.
        DataFileError: a file scipy cannot read, a missing variable, a wrong shape or type, a
            non-finite value, a negative range, or times not strictly increasing.
    """
    folder = require_dir(path, "car-park folder", f"{LOG_FILE} and {BEACON_FILE}")
    log = folder / LOG_FILE
    mat = _load_mat(log)
    scan_times = mat_vector(log, mat, "TimeLaser")
    require_increasing(log, "TimeLaser", scan_times, "s")
    ranges = mat_numeric(log, "Laser", mat_variable(log, mat, "Laser"), (len(scan_times), BEAMS))
    if np.any(ranges < 0):
        scan, beam = np.argwhere(ranges < 0)[0].tolist()
        raise DataFileError(log, None, f"variable 'Laser': negative range {ranges[scan, beam]!r} at scan {scan}, beam {beam}")
    intensity = mat_numeric(log, "Intensity", mat_variable(log, mat, "Intensity"), (len(scan_times), BEAMS))
    control_times = mat_vector(log, mat, "Time_VS")
    require_increasing(log, "Time_VS", control_times, "s")
    speed = mat_vector(log, mat, "Velocity", len(control_times))
    steer = mat_vector(log, mat, "Steering", len(control_times))
    gps_times = mat_vector(log, mat, "TimeGPS")
    require_increasing(log, "TimeGPS", gps_times, "s")
    east = mat_vector(log, mat, "GPSLon", len(gps_times))
    north = mat_vector(log, mat, "GPSLat", len(gps_times))
    beacon_path = folder / BEACON_FILE
    beacons = mat_numeric(beacon_path, "estbeac", mat_variable(beacon_path, _load_mat(beacon_path), "estbeac"), (None, 2))
    return CarparkLog(folder, scan_times, ranges, intensity, control_times, np.column_stack([speed, steer]),
                      gps_times, np.column_stack([east, north]), beacons)


@dataclass(frozen=True)
class CarparkDataset(Dataset):
    """A :class:`~submap_slam.stream.Dataset` with what the car park adds for scoring and plots.

    Attributes:
        beacons: ``(15, 2)`` m, the surveyed beacons (GPS frame, like ``reference``).
        scan_times: ``(m,)`` s, the time of every scan kept (inside the run).
        scan_lines: the line segments of each of those scans (sensor frame), or empty when no
            line extractor was chosen.
    """

    beacons: np.ndarray = None  # type: ignore[assignment]
    scan_times: np.ndarray = None  # type: ignore[assignment]
    scan_lines: tuple[LineFeatures, ...] = ()


class CarparkConfig(BaseModel):
    """The car-park log of a folder; ``load()`` reads it (see the module docstring).

    Attributes:
        path: the folder holding :data:`LOG_FILE` and :data:`BEACON_FILE`.
        extractor: the point extractor turning scans into detections.
        reflectors, poles: their configurations (``max_range`` is set from ``max_range``).
        lines: the line extractor whose segments are kept for plots, or ``None``.
        line_config: its configuration.
        sigma_range: m; sigma_bearing: rad — the detections' noise.
        sigma_v: m/s; sigma_steer: rad — the controls' noise per sample.
        max_range: m, detections beyond it are not made; the sensor's range.
        wheelbase, a, b, H: m, the car (:class:`~submap_slam.models.AckermannLaserModel`).
        max_duration: s after the start to keep; ``None``: all.
        name: dataset name; default ``"carpark"``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    path: Path
    extractor: Literal["reflectors", "poles"] = "reflectors"
    reflectors: ReflectorConfig = ReflectorConfig()
    poles: PoleConfig = PoleConfig()
    lines: Literal["split_and_merge", "incremental", "ransac", "hough"] | None = "split_and_merge"
    line_config: LineConfig = LineConfig()
    sigma_range: float = Field(0.2, gt=0)
    sigma_bearing: float = Field(math.radians(1.0), gt=0)
    sigma_v: float = Field(0.3, ge=0)
    sigma_steer: float = Field(math.radians(2.0), ge=0)
    max_range: float = Field(30.0, gt=0)
    wheelbase: float = Field(2.83, gt=0)
    a: float = 3.78
    b: float = 0.5
    H: float = 0.76
    max_duration: float | None = Field(None, gt=0)
    name: str | None = None

    def read(self) -> CarparkLog:
        return read_carpark(self.path)

    def load(self) -> CarparkDataset:
        """The step stream, with the GPS as ``reference`` and the beacons."""
        return to_dataset(self.read(), self)


def _detections(log: CarparkLog, config: CarparkConfig, scans: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    """``(range, bearing, diameter)`` of each scan in ``scans`` by the configured extractor."""
    out = []
    for i in scans.tolist():
        if config.extractor == "reflectors":
            f = extract_reflectors(log.ranges[i], BEAM_ANGLES, log.intensity[i],
                                   config.reflectors.model_copy(update={"max_range": config.max_range}))
        else:
            f = extract_poles(log.ranges[i], BEAM_ANGLES, config.poles.model_copy(update={"max_range": config.max_range}))
        out.append((f.range, f.bearing, f.diameter))
    return out


def to_dataset(log: CarparkLog, config: CarparkConfig) -> CarparkDataset:
    """The step stream of ``log`` under ``config`` (see the module docstring)."""
    T, U = log.control_times, log.controls
    if len(T) < 2:
        raise DataFileError(log.path / LOG_FILE, None, f"variable 'Time_VS': {len(T)} sample(s); expected at least 2")
    t_start, t_end = float(T[0]), float(T[-1])
    if config.max_duration is not None:
        t_end = min(t_end, t_start + config.max_duration)
    times = snap_times(log.scan_times, T)
    scans = np.flatnonzero((times > t_start + SAME_TIME) & (times <= t_end + SAME_TIME))
    found = _detections(log, config, scans)
    counts = np.array([len(f[0]) for f in found], dtype=np.int64)
    with_det = counts > 0
    event_times = times[scans][with_det]
    z = [np.concatenate([f[j] for f in found]) if found else np.zeros(0) for j in range(3)]

    motion = AckermannLaserModel(wheelbase=config.wheelbase, a=config.a, b=config.b, H=config.H,
                                 sigma_v=config.sigma_v, sigma_steer=config.sigma_steer)
    ends, dt, row, split_cov, bounds = hold_steps(T, t_start, t_end, np.repeat(event_times, counts[with_det]),
                                                  motion.noise_cov(np.zeros(2), 1.0))
    ids = np.full(len(z[0]), UNKNOWN_ID, dtype=np.int64)
    empty = Observations(np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0))
    steps = []
    for k, (end, length) in enumerate(zip(ends.tolist(), dt.tolist())):
        lo, hi = bounds[k], bounds[k + 1]
        obs = Observations(z[0][lo:hi], z[1][lo:hi], ids[lo:hi], z[2][lo:hi]) if hi > lo else empty
        steps.append(Step(end, length, U[row[k]], obs, split_cov.get(k)))

    lines: tuple[LineFeatures, ...] = ()
    if config.lines is not None:
        extract = LINE_EXTRACTORS[config.lines]
        line_config = config.line_config.model_copy(update={"max_range": config.max_range})
        lines = tuple(extract(log.ranges[i], BEAM_ANGLES, line_config) for i in scans.tolist())
    sensor = RangeBearingSensor(sigma_range=config.sigma_range, sigma_bearing=config.sigma_bearing,
                                max_range=config.max_range, field_of_view=math.pi)
    return CarparkDataset(
        name=config.name or "carpark",
        motion=motion,
        sensor=sensor,
        initial_pose=np.zeros(3),
        steps=steps,
        initial_cov=np.zeros((3, 3)),
        start_time=t_start,
        reference=PositionReference(times=log.gps_times.copy(), xy=log.gps_xy.copy(), name="gps"),
        beacons=log.beacons.copy(),
        scan_times=times[scans],
        scan_lines=lines,
    )


def score_beacons(landmarks_xy: np.ndarray, beacons: np.ndarray, alignment: np.ndarray, gate: float = 2.0) -> dict[str, float | int]:
    """A landmark map against surveyed beacons.

    The map (``landmarks_xy (M, 2)`` m, the estimate's world frame) is moved into the beacons'
    frame by ``alignment`` (``(3,)``, e.g. the GPS alignment of
    :func:`~submap_slam.evaluation.metrics.reference_ate`); each beacon is paired with its nearest
    landmark when they are mutual nearest neighbours within ``gate`` m. Then the pairs are aligned
    on their own (:func:`~submap_slam.geometry.align_se2`).

    Returns:
        ``matched`` (beacons paired), ``rms_gps_aligned`` (m, RMS pair distance under
        ``alignment``), ``rms_aligned`` and ``median_aligned`` (m, after the pairs' own alignment;
        NaN with fewer than 3 pairs), ``landmarks`` (M).
    """
    xy = transform_points(np.asarray(alignment, float), np.asarray(landmarks_xy, float).reshape(-1, 2))
    beacons = np.asarray(beacons, float)
    out: dict[str, float | int] = {"matched": 0, "rms_gps_aligned": float("nan"), "rms_aligned": float("nan"),
                                   "median_aligned": float("nan"), "landmarks": len(xy)}
    if len(xy) == 0:
        return out
    dist = np.linalg.norm(beacons[:, None, :] - xy[None, :, :], axis=2)
    nearest, back = dist.argmin(axis=1), dist.argmin(axis=0)
    pair = np.flatnonzero((back[nearest] == np.arange(len(beacons))) & (dist[np.arange(len(beacons)), nearest] <= gate))
    if len(pair) == 0:
        return out
    est, ref = xy[nearest[pair]], beacons[pair]
    out["matched"] = len(pair)
    out["rms_gps_aligned"] = float(np.sqrt(np.mean(np.sum((est - ref) ** 2, axis=1))))
    if len(pair) >= 3:
        own = np.linalg.norm(transform_points(align_se2(est, ref), est) - ref, axis=1)
        out["rms_aligned"], out["median_aligned"] = float(np.sqrt(np.mean(own**2))), float(np.median(own))
    return out


def carpark_kind(arg: str, options: dict[str, Any]) -> CarparkConfig:
    """carpark[:DIR] — the ACFR car park from raw laser scans, GPS, 15 beacons (default: carpark/ of the datasets folder).

    ``DIR`` is taken as given, or relative to the datasets folder (:mod:`~submap_slam.datasets.paths`).
    ``options`` are the other fields of :class:`CarparkConfig` (e.g. ``extractor = "poles"``).
    """
    folder = resolve_data_path(arg, "car-park folder") if arg else find_data("carpark", "car-park folder")
    return CarparkConfig.model_validate({**options, "path": folder})
