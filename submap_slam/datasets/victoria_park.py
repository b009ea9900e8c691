"""Victoria Park (ACFR, Guivant & Nebot), the raw logs: speed/steering, tree detections, GPS.

A folder (``victoria_park/`` of the shared datasets) holds two MATLAB files:

* ``VictoriaParkSinSincronizar.mat``: ``time`` (1×N, s) and ``u`` (2×N: encoder speed m/s,
  steering rad) for N = 61,945 control samples at 40 Hz; ``TLsr`` (1×M, s) and ``zt`` (1×M
  cells, each 3×k) for M = 7249 laser scans: the standard tree detector's output for each
  scan, rows ``[range m; bearing rad; trunk diameter m]`` (52,974 detections). The laser
  bearing runs 0..π from the car's right to its left, π/2 straight ahead (as the original
  ``viewLsr.m`` plots it: ``x = r·cos``, ``y = r·sin`` with the car looking along ``+y``).
  ``aa3_dr.mat`` holds the same controls (``speed``, ``steering``, ``time`` in ms); it is
  not read.
* ``aa3_gpsx.mat``: ``Lo_m``, ``La_m`` (m, local east and north) and ``timeGps`` (ms) for 4466
  fixes, on the controls' clock. The receiver drops out under the trees (fixes come mostly
  along the park's edges) and jumps now and then: it is an evaluation **reference**, not
  ground truth (:class:`~submap_slam.stream.PositionReference`, compared with
  :func:`~submap_slam.evaluation.metrics.reference_ate`).

Every variable is checked: present, the expected shape, finite, times strictly increasing,
bearings inside the laser's 0..π, positive ranges; a problem raises a
:class:`~submap_slam.datasets.parsing.DataFileError` naming the file and the variable (and the
cell or sample).

How the logs become a :class:`~submap_slam.stream.Dataset`:

* **Motion** (:class:`~submap_slam.models.AckermannLaserModel`, ``control = [v_e, α]``): the
  classic model of the car, whose pose is the laser's. Geometry: wheelbase ``L = 2.83`` m,
  encoder offset ``H = 0.76`` m, laser ``b = 0.5`` m left of the centre line and
  ``a = 3.78`` m ahead of the rear axle. The original notes give ``a = 0.95`` m: that is
  the laser ahead of the *front* axle (``a = L + 0.95``), as in the ACFR car-park log (same
  ``L``, ``H``, ``b``; ``a = 3.78``) and in the public filters for this dataset. The data
  agree: a tree seen in two consecutive scans while turning (|α| > 0.15 rad) maps to the
  world, through dead reckoning, with a median mismatch of 0.114 m for ``a = 3.78`` and
  0.221 m for ``a = 0.95`` (0.268 m for ``a = 0``, 0.110 m for ``a = 4.25``: flat beyond
  3.5 m); EKF-SLAM over the first 600 s is 1.4 m from the GPS with ``a = 3.78``, 12.8 m with
  ``a = 0.95``. The laser is to the left: ``b = −0.5`` puts the whole run 14.3 m from the GPS
  against 3.1 m (both at σ = 0.5 m / 2°, see below).
  Positive steering turns left: the dead-reckoned path fits the GPS over the first 60 s to
  1.4 m RMS (after SE(2) alignment), against 7.6 m with the steering negated.
* **Steps**: a control sample holds from its time to the next sample's (zero-order hold);
  every control time and every time of a scan with detections ends a step, so a scan is
  taken exactly at the end of its step (the filter predicts to the laser time, then updates).
  A split piece of a control interval of length ``T`` lasting ``dt`` gets
  ``control_cov = Q·T/dt`` (``Q`` the model's noise), which keeps the pose variance of the whole
  interval what it would be unsplit. Times within 1 µs are one instant. The run starts at the
  first control sample (pose 0 at ``[0, 0, 0]`` with zero covariance: the world frame is the
  laser's start pose) and ends at the last one (or ``max_duration`` after the start). Scans
  at or before the start have no step to ride on and are dropped with a warning (the first
  scan, 0.12 s before the first control sample, while the car stands still).
* **Detections**: ``bearing = laser bearing − π/2`` (0 ahead, positive to the left, the
  project's convention; :func:`laser_bearing_to_robot`), ``landmark_id = UNKNOWN_ID`` (the
  trees are not labelled), the trunk diameter in ``Observations.diameter``. Detections
  beyond ``max_range`` are dropped.
* **Reference**: every GPS fix, times in s (``Dataset.reference``). No ground truth.

**Noise** (the logs carry none). Chosen on the whole run, EKF-SLAM with nearest-neighbour
association (``ekf``, ``nn``, default gates), by the GPS trajectory error
(:func:`~submap_slam.evaluation.metrics.reference_ate`; RMSE over all fixes / without the 3 fixes that are
more than 10 m off, GPS jumps) and by the innovations:

* Residuals of the matched detections against the filter's map (first 400 s, detections to
  75 m, σ = 0.5 m / 2°): robust spreads
  (1.4826·MAD) 0.27 m in range (the same at every distance) and 0.018 rad in bearing (0.033 rad
  below 10 m, where a trunk is wide), with heavy, skewed tails: 5–95 % quantiles −0.57..+1.0 m
  and −0.03..+0.07 rad. No Gaussian fits both the core and the tails: σ near the core
  (0.1–0.25 m, 0.3–1°) makes the χ² gates split trees into duplicates and drift (GPS error
  2.4–9.5 m over the first 400 s, against 1.2 m), so the defaults cover the tails instead:
  ``sigma_range = 1.0`` m and ``sigma_bearing = 0.05`` rad (2.9°) give 2.75 / 1.82 m over the
  whole run; 0.5 m / 2° give 3.06 / 2.26 m, 0.5 m / 1.4° 6.6 / 2.8 m, 1.5 m / 2.9° 2.67 /
  1.69 m with ever more detections rejected as ambiguous. The mean NIS per degree of freedom
  is then about 0.1, not 1: the filter is conservative for the core of the errors.
* Controls, per 40 Hz sample: ``sigma_v = 0.3`` m/s and ``sigma_steer = 2°`` (compared at
  0.5 m / 2°). A tighter ``sigma_v = 0.1`` drifts (16.9 / 4.2 m over the whole run: the speed
  errors are not white, a scale error perhaps), ``sigma_steer`` of 0.6° or 5.7° does a little
  worse than 2° (1.69 and 1.61 m against 1.41 m over the first 600 s).
* ``max_range = 30`` m leaves out 29 % of the detections (they reach 75 m); 75 m does barely
  better (2.89 m against 3.06 m at 0.5 m / 2°) for 1.6× the landmarks and about 1.7× the time,
  20 m does worse (5.0 against 1.4 m over the first 600 s).

The median GPS error of the best runs is 1.1–1.3 m: differences of a few decimetres between
settings are within what the GPS (and its unknown mounting offset from the laser) can tell apart.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io
from pydantic import BaseModel, ConfigDict, Field

from ..geometry import wrap_angle
from ..models import AckermannLaserModel, RangeBearingSensor
from ..stream import UNKNOWN_ID, Dataset, Observations, PositionReference, Step
from .mat_files import mat_numeric, mat_variable, mat_vector, require_increasing
from .parsing import DataFileError
from .paths import find_data, require_dir, require_file, resolve_data_path
from .zero_order_hold import SAME_TIME, hold_steps, snap_times

__all__ = [
    "VictoriaParkLog",
    "VictoriaParkConfig",
    "read_victoria_park",
    "to_dataset",
    "laser_bearing_to_robot",
    "vp_kind",
    "LOG_FILE",
    "GPS_FILE",
]

LOG_FILE = "VictoriaParkSinSincronizar.mat"
"""Controls and tree detections."""
GPS_FILE = "aa3_gpsx.mat"
"""GPS fixes."""

DEFAULT_SIGMA_RANGE = 1.0
"""m (see the module docstring for how the noise defaults were chosen)."""
DEFAULT_SIGMA_BEARING = 0.05
"""rad."""
DEFAULT_SIGMA_V = 0.3
"""m/s per control sample."""
DEFAULT_SIGMA_STEER = math.radians(2.0)
"""rad per control sample."""
DEFAULT_MAX_RANGE = 30.0
"""m."""


def laser_bearing_to_robot(bearing: np.ndarray) -> np.ndarray:
    """Laser bearings (rad, 0..π from the car's right to its left, π/2 ahead) in the project's
    convention (rad, 0 ahead, counter-clockwise positive, wrapped to ``[-π, π)``)."""
    return wrap_angle(np.asarray(bearing, dtype=float) - 0.5 * math.pi)


@dataclass(frozen=True)
class VictoriaParkLog:
    """The raw logs of a Victoria Park folder, parsed and checked (see the module docstring).

    Attributes:
        path: the folder.
        control_times: ``(n,)`` s, strictly increasing.
        controls: ``(n, 2)`` ``[v_e, α]`` (m/s, rad) holding from each time to the next.
        scan_times: ``(m,)`` s, strictly increasing.
        scan_offsets: ``(m + 1,)`` the detections of scan ``i`` are rows
            ``scan_offsets[i]:scan_offsets[i + 1]`` of ``detections``.
        detections: ``(d, 3)`` ``[range m, laser bearing rad (0..π, π/2 ahead), diameter m]``.
        gps_times: ``(g,)`` s, strictly increasing.
        gps_xy: ``(g, 2)`` m, local ``[east, north]``.
    """

    path: Path
    control_times: np.ndarray
    controls: np.ndarray
    scan_times: np.ndarray
    scan_offsets: np.ndarray
    detections: np.ndarray
    gps_times: np.ndarray
    gps_xy: np.ndarray

    @property
    def num_detections(self) -> int:
        return len(self.detections)

    @property
    def detection_times(self) -> np.ndarray:
        """``(d,)`` s, the time of the scan of each detection."""
        return np.repeat(self.scan_times, np.diff(self.scan_offsets))


def _load_mat(path: Path) -> dict[str, Any]:
    require_file(path, "Victoria Park MATLAB file")
    try:
        return scipy.io.loadmat(path)
    except (ValueError, TypeError, NotImplementedError, scipy.io.matlab.MatReadError) as err:
        raise DataFileError(path, None, f"not a MATLAB .mat file scipy can read ({err})") from None


def _detections(path: Path, cells: np.ndarray, num_scans: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``zt`` cells as ``(offsets (m + 1,), detections (d, 3))``."""
    if cells.dtype != object or cells.size != num_scans or cells.ndim != 2 or 1 not in cells.shape:
        raise DataFileError(
            path,
            None,
            f"variable 'zt' is {cells.dtype} of shape {cells.shape}; expected a 1×{num_scans} cell array (one per TLsr time)",
        )
    blocks = []
    for i, cell in enumerate(cells.ravel()):
        cell = np.asarray(cell)
        if cell.size == 0:
            blocks.append(np.zeros((0, 3)))
            continue
        z = mat_numeric(path, f"zt{{{i + 1}}}", cell, (3, None)).T
        if np.any(z[:, 0] <= 0) or np.any((z[:, 1] < 0) | (z[:, 1] > math.pi)) or np.any(z[:, 2] < 0):
            raise DataFileError(
                path,
                None,
                f"variable 'zt' cell {i + 1} (scan {i}): expected rows [range > 0 m; laser bearing in 0..π rad; "
                f"diameter >= 0 m], got ranges {z[:, 0].min():.3g}..{z[:, 0].max():.3g}, "
                f"bearings {z[:, 1].min():.3g}..{z[:, 1].max():.3g}, diameters from {z[:, 2].min():.3g}",
            )
        blocks.append(z)
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in blocks])]).astype(np.int64)
    return offsets, np.concatenate(blocks) if blocks else np.zeros((0, 3))


def read_victoria_park(path: str | os.PathLike[str]) -> VictoriaParkLog:
    """Read and check the raw logs in folder ``path`` (:data:`LOG_FILE` and :data:`GPS_FILE`).

    Raises:
        FileNotFoundError: the folder or a file is missing.
        DataFileError: a file scipy cannot read, a missing variable, a wrong shape or type, a
            non-finite value, times not strictly increasing, or a detection out of its ranges.
    """
    folder = require_dir(path, "Victoria Park folder", f"{LOG_FILE} and {GPS_FILE}")
    log_path = folder / LOG_FILE
    mat = _load_mat(log_path)
    control_times = mat_vector(log_path, mat, "time")
    n = len(control_times)
    controls = mat_numeric(log_path, "u", mat_variable(log_path, mat, "u"), (2, n)).T.copy()
    require_increasing(log_path, "time", control_times, "s")
    scan_times = mat_vector(log_path, mat, "TLsr")
    require_increasing(log_path, "TLsr", scan_times, "s")
    offsets, detections = _detections(log_path, np.asarray(mat_variable(log_path, mat, "zt")), len(scan_times))

    gps_path = folder / GPS_FILE
    gps = _load_mat(gps_path)
    gps_ms = mat_vector(gps_path, gps, "timeGps")
    require_increasing(gps_path, "timeGps", gps_ms, "ms")
    east = mat_vector(gps_path, gps, "Lo_m", len(gps_ms))
    north = mat_vector(gps_path, gps, "La_m", len(gps_ms))
    return VictoriaParkLog(
        path=folder,
        control_times=control_times,
        controls=controls,
        scan_times=scan_times,
        scan_offsets=offsets,
        detections=detections,
        gps_times=gps_ms / 1000.0,
        gps_xy=np.column_stack([east, north]),
    )


def to_dataset(log: VictoriaParkLog, config: "VictoriaParkConfig") -> Dataset:
    """The step stream of ``log`` under ``config`` (see the module docstring)."""
    T, U = log.control_times, log.controls
    if len(T) < 2:
        raise DataFileError(log.path / LOG_FILE, None, f"{len(T)} control sample(s); expected at least 2")
    t_start, t_end = float(T[0]), float(T[-1])
    if config.max_duration is not None:
        t_end = min(t_end, t_start + config.max_duration)

    times = snap_times(log.detection_times, T)
    z = log.detections
    early = times <= t_start + SAME_TIME
    if np.any(early):
        warnings.warn(
            f"{log.path / LOG_FILE}: dropped {int(early.sum())} detection(s) of "
            f"{len(np.unique(times[early]))} scan(s) at or before the first control sample ({t_start:.3f} s), "
            "where no step ends",
            UserWarning,
            stacklevel=3,
        )
    keep = ~early & (times <= t_end + SAME_TIME) & (z[:, 0] <= config.max_range)
    d_times, z = times[keep], z[keep]

    motion = AckermannLaserModel(
        wheelbase=config.wheelbase, a=config.a, b=config.b, H=config.H,
        sigma_v=config.sigma_v, sigma_steer=config.sigma_steer,
    )  # fmt: skip
    ends, dt, row, split_cov, bounds = hold_steps(T, t_start, t_end, d_times, motion.noise_cov(np.zeros(2), 1.0))
    ranges, bearings, diameters = z[:, 0].copy(), laser_bearing_to_robot(z[:, 1]), z[:, 2].copy()
    ids = np.full(len(z), UNKNOWN_ID, dtype=np.int64)
    empty = Observations(np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0))
    controls = U[row]
    steps = []
    for k, (end, length) in enumerate(zip(ends.tolist(), dt.tolist())):
        lo, hi = bounds[k], bounds[k + 1]
        obs = Observations(ranges[lo:hi], bearings[lo:hi], ids[lo:hi], diameters[lo:hi]) if hi > lo else empty
        steps.append(Step(end, length, controls[k], obs, split_cov.get(k)))

    sensor = RangeBearingSensor(  # the laser scans the half plane ahead
        sigma_range=config.sigma_range, sigma_bearing=config.sigma_bearing, max_range=config.max_range,
        field_of_view=math.pi,
    )
    return Dataset(
        name=config.name or "victoria_park",
        motion=motion,
        sensor=sensor,
        initial_pose=np.zeros(3),
        steps=steps,
        initial_cov=np.zeros((3, 3)),
        start_time=t_start,
        reference=PositionReference(times=log.gps_times.copy(), xy=log.gps_xy.copy(), name="gps"),
    )


class VictoriaParkConfig(BaseModel):
    """The raw Victoria Park logs of a folder; ``load()`` reads them (see the module docstring).

    Attributes:
        path: the folder holding :data:`LOG_FILE` and :data:`GPS_FILE`.
        sigma_range: m, range noise of a tree detection.
        sigma_bearing: rad, bearing noise.
        sigma_v: m/s, encoder-speed noise per control sample.
        sigma_steer: rad, steering noise per control sample.
        max_range: m, detections beyond it are dropped; also the sensor's range for
            association candidates.
        wheelbase, a, b, H: m, the car's geometry (:class:`~submap_slam.models.AckermannLaserModel`).
        max_duration: s, keep only this long after the start; ``None``: everything.
        name: dataset name; default ``"victoria_park"``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    path: Path
    sigma_range: float = Field(DEFAULT_SIGMA_RANGE, gt=0)
    sigma_bearing: float = Field(DEFAULT_SIGMA_BEARING, gt=0)
    sigma_v: float = Field(DEFAULT_SIGMA_V, ge=0)
    sigma_steer: float = Field(DEFAULT_SIGMA_STEER, ge=0)
    max_range: float = Field(DEFAULT_MAX_RANGE, gt=0)
    wheelbase: float = Field(2.83, gt=0)
    a: float = 3.78
    b: float = 0.5
    H: float = 0.76
    max_duration: float | None = Field(None, gt=0)
    name: str | None = None

    def read(self) -> VictoriaParkLog:
        """The folder's parsed logs (see :func:`read_victoria_park`)."""
        return read_victoria_park(self.path)

    def load(self) -> Dataset:
        """The step stream, with the GPS as ``Dataset.reference``."""
        return to_dataset(self.read(), self)


def vp_kind(arg: str, options: dict[str, Any]) -> VictoriaParkConfig:
    """vp[:DIR] — the raw Victoria Park logs with their GPS (default: victoria_park/ of the datasets folder).

    ``DIR`` is taken as given, or, when it does not exist there, relative to the datasets folder
    (:mod:`~submap_slam.datasets.paths`). ``options`` are the other fields of
    :class:`VictoriaParkConfig`.
    """
    folder = resolve_data_path(arg, "Victoria Park folder") if arg else find_data("victoria_park", "Victoria Park folder")
    return VictoriaParkConfig.model_validate({**options, "path": folder})
