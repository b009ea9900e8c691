"""All robots of a UTIAS MRCLAM dataset folder as one :class:`~submap_slam.multirobot.MultiRobotDataset`.

Each robot's step stream is :func:`~submap_slam.datasets.mrclam.to_dataset` of its log (the
single-robot loader: same start, steps, noise defaults and truth; see
``submap_slam/datasets/mrclam.py``); the logs share one clock. The measurements of other robots'
barcodes, which the single-robot loader drops, become robot-to-robot detections
(:class:`~submap_slam.multirobot.RobotDetections`): observer = the log's robot, target = the
barcode's subject (1–5), at the measurement's time snapped to the observer's odometry times;
those at or before either robot's start or after either's end are dropped.

**Noise of the robot detections** (the files give none): measured on dataset 1 against the
Vicon poses of both robots (:func:`robot_detection_residuals`; ``tests/test_multirobot.py``
prints the figures), ``DEFAULT_ROBOT_SIGMA_RANGE`` and ``DEFAULT_ROBOT_SIGMA_BEARING``.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..geometry import wrap_angle
from ..models import RangeBearingSensor
from ..multirobot import MultiRobotDataset, RobotDetections
from .mrclam import (
    DEFAULT_SIGMA_BEARING,
    DEFAULT_SIGMA_OMEGA,
    DEFAULT_SIGMA_RANGE,
    DEFAULT_SIGMA_V,
    NUM_ROBOTS,
    MRCLAMConfig,
    RobotLog,
    read_robot_log,
    to_dataset,
)
from .paths import resolve_data_path
from .zero_order_hold import SAME_TIME, snap_times

__all__ = ["MRCLAMMultiConfig", "robot_detections", "robot_detection_residuals", "mrclam_multi_kind"]

DEFAULT_ROBOT_SIGMA_RANGE = 0.16
"""m, range noise of a robot-to-robot detection (see the module docstring)."""
DEFAULT_ROBOT_SIGMA_BEARING = 0.045
"""rad."""


class MRCLAMMultiConfig(BaseModel):
    """Several robots of an MRCLAM dataset folder; ``load()`` reads them.

    Attributes:
        path: the dataset folder.
        robots: which robots, in order (the first is the one whose frame is the world's).
        sigma_range, sigma_bearing, sigma_v, sigma_omega, max_range, max_duration, strict,
            check_landmark_truth: as in :class:`~submap_slam.datasets.mrclam.MRCLAMConfig`, for every robot.
        robot_sigma_range, robot_sigma_bearing: noise of the robot-to-robot detections (m, rad).
        name: dataset name; default ``"<folder>_robots<1..5>"``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    path: Any
    robots: tuple[int, ...] = tuple(range(1, NUM_ROBOTS + 1))
    sigma_range: float = Field(DEFAULT_SIGMA_RANGE, gt=0)
    sigma_bearing: float = Field(DEFAULT_SIGMA_BEARING, gt=0)
    sigma_v: float = Field(DEFAULT_SIGMA_V, ge=0)
    sigma_omega: float = Field(DEFAULT_SIGMA_OMEGA, ge=0)
    max_range: float = Field(10.0, gt=0)
    max_duration: float | None = Field(None, gt=0)
    strict: bool = False
    check_landmark_truth: bool = False
    robot_sigma_range: float = Field(DEFAULT_ROBOT_SIGMA_RANGE, gt=0)
    robot_sigma_bearing: float = Field(DEFAULT_ROBOT_SIGMA_BEARING, gt=0)
    name: str | None = None

    @field_validator("robots")
    @classmethod
    def _check_robots(cls, robots: tuple[int, ...]) -> tuple[int, ...]:
        if not robots or len(set(robots)) != len(robots) or not all(1 <= r <= NUM_ROBOTS for r in robots):
            raise ValueError(f"robots: distinct robot numbers in 1..{NUM_ROBOTS}, at least one; got {list(robots)}")
        return robots

    def _robot_config(self, robot: int) -> MRCLAMConfig:
        return MRCLAMConfig(path=self.path, robot=robot, sigma_range=self.sigma_range, sigma_bearing=self.sigma_bearing,
                            sigma_v=self.sigma_v, sigma_omega=self.sigma_omega, max_range=self.max_range,
                            max_duration=self.max_duration, check_landmark_truth=self.check_landmark_truth,
                            strict=self.strict, name=f"robot{robot}")

    def read(self) -> list[RobotLog]:
        return [read_robot_log(self.path, r, self.strict) for r in self.robots]

    def load(self) -> MultiRobotDataset:
        logs = self.read()
        robots = [to_dataset(log, self._robot_config(log.robot)) for log in logs]
        sensor = RangeBearingSensor(sigma_range=self.robot_sigma_range, sigma_bearing=self.robot_sigma_bearing,
                                    max_range=self.max_range)
        spans = [(d.start_time, d.steps[-1].time if d.steps else d.start_time) for d in robots]
        detections = robot_detections(logs, list(self.robots), [d.times for d in robots], spans)
        name = self.name or f"{logs[0].path.name}_robots{''.join(map(str, self.robots))}"
        return MultiRobotDataset(name, robots, [d.name for d in robots], detections, sensor)


def robot_detections(logs: list[RobotLog], numbers: list[int], pose_times: list[np.ndarray],
                     spans: list[tuple[float, float]]) -> RobotDetections:
    """The robot-to-robot detections of ``logs`` among the robots ``numbers`` (indices into
    them), each at a pose time of its observer (``pose_times``), inside both robots' ``spans``
    ``(start, end)`` (s); detections of robots not in ``numbers`` are dropped and counted in a warning."""
    index = {n: i for i, n in enumerate(numbers)}
    rows, other = [], 0
    for o, log in enumerate(logs):
        sel = log.is_robot
        targets = log.measurement_subjects[sel]
        times = snap_times(log.measurement_times[sel], pose_times[o])
        z = log.measurements[sel]
        for t, subject, (r, b) in zip(times.tolist(), targets.tolist(), z.tolist()):
            if subject not in index:
                other += 1
                continue
            tgt = index[subject]
            if tgt == o:
                continue
            if t <= max(spans[o][0], spans[tgt][0]) + SAME_TIME or t > min(spans[o][1], spans[tgt][1]) + SAME_TIME:
                continue
            rows.append((t, o, tgt, r, b))
    if other:
        warnings.warn(f"{logs[0].path}: dropped {other} detection(s) of robots not loaded", UserWarning, stacklevel=3)
    if not rows:
        return RobotDetections.empty()
    table = np.array(sorted(rows), dtype=float)
    return RobotDetections(table[:, 0], table[:, 1].astype(np.int64), table[:, 2].astype(np.int64),
                           table[:, 3].copy(), table[:, 4].copy())


def robot_detection_residuals(logs: list[RobotLog], detections: RobotDetections) -> np.ndarray:
    """``(n, 2)`` measured minus true ``[range, bearing]`` of each detection, from the ground
    truth of both robots interpolated at its time (NaN outside the truth)."""
    out = np.full((len(detections), 2), np.nan)
    for k in range(len(detections)):
        t = detections.time[k : k + 1]
        a = logs[detections.observer[k]].groundtruth_at(t)[0]
        b = logs[detections.target[k]].groundtruth_at(t)[0]
        d = b[:2] - a[:2]
        out[k] = [detections.range[k] - np.hypot(*d), wrap_angle(detections.bearing[k] - (np.arctan2(d[1], d[0]) - a[2]))]
    return out


def mrclam_multi_kind(arg: str, options: dict[str, Any]) -> MRCLAMMultiConfig:
    """mrclam:DIR (no #N) — every robot of a UTIAS MRCLAM dataset folder as one multi-robot dataset.

    ``options`` are the fields of :class:`MRCLAMMultiConfig` (e.g. ``robots``, ``max_duration``).
    """
    if not arg:
        raise ValueError("mrclam: needs a dataset folder, e.g. mrclam:mrclam/MRCLAM_Dataset1")
    if "#" in arg:
        raise ValueError(f"mrclam:{arg}: a multi-robot dataset takes the folder alone (no #N)")
    return MRCLAMMultiConfig.model_validate({**options, "path": resolve_data_path(arg, "MRCLAM dataset folder")})
